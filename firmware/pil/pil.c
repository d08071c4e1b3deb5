// The processor-in-the-loop board: libsimavr's ATmega32U4 running the firmware's .elf, with
// what the robot's board wires to it emulated on the AVR's own pins and buses:
//
//   - the GY-80 on TWI: ADXL345 (0x53), L3G4200D (0x69), HMC5883L (0x1E), each with its
//     register map (ID registers, configuration writes that change its scale and power,
//     data registers, data-ready flags), fed raw counts by the caller;
//   - the wheel encoder's A (D7 = PE6, INT6) and B (D0 = PD2) as pin levels, one edge at a
//     time, spread over the step;
//   - IN1 (D4 = PD4), IN2 (D5 = PC6) read from the port registers, and the duty of ENA
//     (D9 = PB5, OC1A) from Timer1's mode, TOP, OCR1A and the compare-output bits;
//   - USART1 as a byte queue each way (the caller bridges it to a pty or a socket);
//   - the EEPROM as a byte image the caller loads and saves (a file).
//
// Time moves only in pil_step: the caller runs the AVR a given number of cycles, then
// steps its physics. A cycle mark on chosen code addresses measures the firmware's work
// per control period (see pil_marks). Loaded from Python over ctypes (firmware/pil/board.py).
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <simavr/avr_eeprom.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_twi.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

#define F_CPU 16000000UL
#define EEPROM_SIZE 1024
#define TX_CAP 65536
#define RX_CAP 65536

// ATmega32U4 data-space addresses (datasheet register summary).
#define R_PORTB 0x25
#define R_PORTC 0x28
#define R_PORTD 0x2B
#define R_TCCR1A 0x80
#define R_TCCR1B 0x81
#define R_ICR1L 0x86
#define R_ICR1H 0x87
#define R_OCR1AL 0x88
#define R_OCR1AH 0x89

enum { DEV_ACCEL = 0, DEV_GYRO = 1, DEV_MAG = 2, N_DEV = 3 };
static const uint8_t dev_addr[N_DEV] = {0x53, 0x69, 0x1E};

typedef struct {
  uint8_t reg[256];
  uint8_t ptr;        // register pointer
  uint8_t wrote;      // bytes written since the address in this transaction
  uint8_t ready;      // a sample is latched that was not read yet
  uint8_t autoinc;    // L3G4200D: the sub-address had its MSB set
} chip_t;

typedef struct pil {
  avr_t* avr;
  chip_t chip[N_DEV];
  int selected;       // index of the addressed chip, or -1
  uint8_t sel_addr;   // the address byte (with R/W) it answered
  uint32_t unknown_addr_count;  // transactions to addresses no chip answers (e.g. 0x77)
  uint8_t unknown_addr_last;
  uint32_t twi_bytes;           // bytes on the bus (address and data), for timing notes

  // encoder
  int32_t enc_count;
  uint8_t enc_a, enc_b;
  avr_irq_t* irq_enc_a;
  avr_irq_t* irq_enc_b;

  // USART1
  avr_irq_t* irq_uart_in;
  int uart_xon;
  uint8_t rx_q[RX_CAP];   // host -> AVR
  uint32_t rx_head, rx_tail;
  uint8_t tx_q[TX_CAP];   // AVR -> host
  uint32_t tx_head, tx_tail;
  uint32_t tx_dropped;
  uint64_t rx_next_cycle;
  uint32_t rx_gap_cycles;

  // cycle marks: code addresses whose entry the run loop records
  uint32_t mark_pc[4];
  uint32_t n_marks;
  uint64_t mark_cycle[4];     // the last entry
  uint32_t mark_hits[4];
  // control periods: from mark 0 (the sensor read) to the next entry of mark 1 (the
  // loop's poll of the clock); protocol work: from mark 2 (a byte read) to mark 1.
  uint64_t period_start;
  int in_period;
  uint64_t proto_start;
  int in_proto;
  uint32_t* work_log;   // one entry per finished period: its work cycles
  uint32_t work_cap, work_n;
  uint64_t proto_accum;  // protocol cycles since the last period began
  uint32_t* proto_log;   // protocol cycles folded into each period
  uint32_t* profile;     // cycles per flash word while profiling (NULL: off)
  // code ranges [lo, hi) of the host link's driver (the USART's, in this build): their
  // cycles inside the windows above are logged apart, per period
  uint32_t link_lo[16], link_hi[16];
  uint32_t n_link;
  uint64_t link_accum;
  uint32_t* link_log;
} pil_t;

// --- TWI slaves -------------------------------------------------------------------------

static int chip_for(uint8_t addr7) {
  for (int i = 0; i < N_DEV; ++i)
    if (dev_addr[i] == addr7) return i;
  return -1;
}

static void chip_defaults(pil_t* p) {
  memset(p->chip, 0, sizeof p->chip);
  chip_t* a = &p->chip[DEV_ACCEL];
  a->reg[0x00] = 0xE5;  // DEVID
  a->reg[0x2C] = 0x0A;  // BW_RATE: 100 Hz
  a->reg[0x30] = 0x02;  // INT_SOURCE: watermark bit as after reset (no data yet)
  chip_t* g = &p->chip[DEV_GYRO];
  g->reg[0x0F] = 0xD3;  // WHO_AM_I
  g->reg[0x20] = 0x07;  // CTRL_REG1: power-down, axes enabled
  chip_t* m = &p->chip[DEV_MAG];
  m->reg[0x00] = 0x10;  // CRA: 15 Hz
  m->reg[0x01] = 0x20;  // CRB: gain 1090 LSB/Ga
  m->reg[0x02] = 0x01;  // MODE: single measurement
  m->reg[0x0A] = 'H';
  m->reg[0x0B] = '4';
  m->reg[0x0C] = '3';
  p->selected = -1;
}

// Registers a write may change (the rest are read-only).
static int writable(int dev, uint8_t r) {
  switch (dev) {
    case DEV_ACCEL: return (r >= 0x1D && r <= 0x2A) || (r >= 0x2C && r <= 0x2F) || r == 0x31 || r == 0x38;
    case DEV_GYRO: return (r >= 0x20 && r <= 0x25) || r == 0x2E || r == 0x30 || (r >= 0x32 && r <= 0x38);
    case DEV_MAG: return r <= 0x02;
  }
  return 0;
}

static uint8_t chip_read(pil_t* p, int dev) {
  chip_t* c = &p->chip[dev];
  uint8_t r = c->ptr, v = c->reg[r];
  if (dev == DEV_ACCEL) {
    if (r >= 0x32 && r <= 0x37) { c->ready = 0; c->reg[0x30] &= (uint8_t)~0x80; }
    c->ptr = (uint8_t)(r + 1);  // multi-byte reads always increment
  } else if (dev == DEV_GYRO) {
    if (r >= 0x28 && r <= 0x2D) { c->ready = 0; c->reg[0x27] &= (uint8_t)~0x0F; }
    if (c->autoinc) c->ptr = (uint8_t)((r + 1) & 0x7F);  // only with the sub-address MSB
  } else {
    if (r >= 0x03 && r <= 0x08) { c->ready = 0; c->reg[0x09] &= (uint8_t)~0x01; }
    c->ptr = r == 0x08 ? 0x03 : r >= 0x0C ? 0x00 : (uint8_t)(r + 1);
  }
  return v;
}

static void chip_write(pil_t* p, int dev, uint8_t v) {
  chip_t* c = &p->chip[dev];
  if (c->wrote++ == 0) {  // the first byte is the register address
    if (dev == DEV_GYRO) { c->autoinc = (v & 0x80) ? 1 : 0; c->ptr = v & 0x7F; }
    else c->ptr = v;
    return;
  }
  if (writable(dev, c->ptr)) c->reg[c->ptr] = v;
  if (dev == DEV_GYRO) { if (c->autoinc) c->ptr = (uint8_t)((c->ptr + 1) & 0x7F); }
  else c->ptr = (uint8_t)(c->ptr + 1);
}

static void twi_hook(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  pil_t* p = (pil_t*)param;
  avr_twi_msg_irq_t v;
  v.u.v = value;
  avr_irq_t* to_avr = avr_io_getirq(p->avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
  if (v.u.twi.msg & TWI_COND_STOP) p->selected = -1;
  if (v.u.twi.msg & TWI_COND_START) {
    ++p->twi_bytes;
    p->selected = chip_for(v.u.twi.addr >> 1);
    if (p->selected >= 0) {
      p->sel_addr = v.u.twi.addr;
      p->chip[p->selected].wrote = 0;
      avr_raise_irq(to_avr, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
    } else {
      ++p->unknown_addr_count;
      p->unknown_addr_last = v.u.twi.addr >> 1;
    }
  }
  if (p->selected < 0) return;
  if (v.u.twi.msg & TWI_COND_WRITE) {
    ++p->twi_bytes;
    avr_raise_irq(to_avr, avr_twi_irq_msg(TWI_COND_ACK, p->sel_addr, 1));
    chip_write(p, p->selected, v.u.twi.data);
  }
  if (v.u.twi.msg & TWI_COND_READ) {
    ++p->twi_bytes;
    uint8_t data = chip_read(p, p->selected);
    avr_raise_irq(to_avr, avr_twi_irq_msg(TWI_COND_READ, p->sel_addr, data));
  }
}

static int16_t clamp16(int32_t v, int32_t lo, int32_t hi) {
  return (int16_t)(v < lo ? lo : v > hi ? hi : v);
}

// A new ADXL345 sample, in counts of full resolution ±2 g (256 LSB/g). The chip's
// DATA_FORMAT decides what its registers hold: 10-bit mode scales by the range, full
// resolution keeps 4 mg/LSB and widens the range. Nothing changes unless POWER_CTL
// has the measure bit.
void pil_accel(pil_t* p, int x, int y, int z) {
  chip_t* c = &p->chip[DEV_ACCEL];
  if (!(c->reg[0x2D] & 0x08)) return;
  uint8_t fmt = c->reg[0x31], range = fmt & 0x03;
  int full = (fmt & 0x08) != 0;
  int32_t v[3] = {x, y, z};
  for (int k = 0; k < 3; ++k) {
    int32_t n = full ? v[k] : v[k] / (1 << range);
    int32_t lim = full ? (512 << range) : 512;
    int16_t o = clamp16(n, -lim, lim - 1);
    if (fmt & 0x04) o = (int16_t)(o << (full ? 6 - range : 6));  // left-justified (rare)
    c->reg[0x32 + 2 * k] = (uint8_t)(o & 0xFF);
    c->reg[0x33 + 2 * k] = (uint8_t)((o >> 8) & 0xFF);
  }
  c->reg[0x30] |= 0x80;  // DATA_READY
  c->ready = 1;
}

// A new L3G4200D sample, in counts at ±250 dps (8.75 mdps/digit). CTRL_REG4's FS bits
// scale it; CTRL_REG1's PD bit must be set (normal mode). BLE (big-endian) honoured.
void pil_gyro(pil_t* p, int x, int y, int z) {
  chip_t* c = &p->chip[DEV_GYRO];
  if (!(c->reg[0x20] & 0x08)) return;
  uint8_t fs = (c->reg[0x23] >> 4) & 0x03;
  int div = fs == 0 ? 1 : fs == 1 ? 2 : 8;  // 8.75, 17.5, 70 mdps/digit
  int big = (c->reg[0x23] & 0x40) != 0;
  int32_t v[3] = {x, y, z};
  uint8_t en[3] = {0x02, 0x01, 0x04};  // CTRL_REG1 Xen = bit 1, Yen = bit 0, Zen = bit 2
  for (int k = 0; k < 3; ++k) {
    if (!(c->reg[0x20] & en[k])) continue;
    int16_t o = clamp16(v[k] / div, -32768, 32767);
    uint8_t lo = (uint8_t)(o & 0xFF), hi = (uint8_t)((o >> 8) & 0xFF);
    c->reg[0x28 + 2 * k] = big ? hi : lo;
    c->reg[0x29 + 2 * k] = big ? lo : hi;
  }
  if (c->ready) c->reg[0x27] |= 0xF0;  // overrun: the last sample was never read
  c->reg[0x27] |= 0x0F;                // ZYXDA and each axis
  c->ready = 1;
}

// A new HMC5883L sample, in counts at gain 1090 LSB/Ga, in register order x, z, y;
// -4096 is the overflow code. CRB's gain scales it; the mode must be continuous or
// single (single then goes idle).
void pil_mag(pil_t* p, int x, int z, int y) {
  static const int gain[8] = {1370, 1090, 820, 660, 440, 390, 330, 230};
  chip_t* c = &p->chip[DEV_MAG];
  uint8_t mode = c->reg[0x02] & 0x03;
  if (mode >= 2) return;
  int g = gain[(c->reg[0x01] >> 5) & 0x07];
  int32_t v[3] = {x, z, y};
  for (int k = 0; k < 3; ++k) {
    int32_t n = v[k] == -4096 ? -4096 : (int32_t)((int64_t)v[k] * g / 1090);
    if (n != -4096 && (n < -2048 || n > 2047)) n = -4096;
    c->reg[0x03 + 2 * k] = (uint8_t)((n >> 8) & 0xFF);
    c->reg[0x04 + 2 * k] = (uint8_t)(n & 0xFF);
  }
  c->reg[0x09] |= 0x01;  // RDY
  c->ready = 1;
  if (mode == 1) c->reg[0x02] = (uint8_t)((c->reg[0x02] & ~0x03) | 0x03);
}

uint8_t pil_chip_reg(pil_t* p, int dev, int reg) { return p->chip[dev].reg[reg & 0xFF]; }
uint32_t pil_unknown_addr_count(pil_t* p) { return p->unknown_addr_count; }
uint32_t pil_twi_bytes(pil_t* p) { return p->twi_bytes; }

// --- USART1 -----------------------------------------------------------------------------

static void uart_out_hook(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  pil_t* p = (pil_t*)param;
  uint32_t next = (p->tx_head + 1) % TX_CAP;
  if (next == p->tx_tail) { ++p->tx_dropped; return; }
  p->tx_q[p->tx_head] = (uint8_t)value;
  p->tx_head = next;
}

static void uart_xon_hook(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq; (void)value;
  ((pil_t*)param)->uart_xon = 1;
}

static void uart_xoff_hook(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq; (void)value;
  ((pil_t*)param)->uart_xon = 0;
}

// Bytes from the host, queued; they reach the USART no faster than one per
// rx_gap_cycles (pil_new: 115,200 bytes... see pil_set_rx_gap).
int pil_uart_write(pil_t* p, const uint8_t* data, int n) {
  int k = 0;
  for (; k < n; ++k) {
    uint32_t next = (p->rx_head + 1) % RX_CAP;
    if (next == p->rx_tail) break;
    p->rx_q[p->rx_head] = data[k];
    p->rx_head = next;
  }
  return k;
}

int pil_uart_read(pil_t* p, uint8_t* out, int max) {
  int k = 0;
  while (k < max && p->tx_tail != p->tx_head) {
    out[k++] = p->tx_q[p->tx_tail];
    p->tx_tail = (p->tx_tail + 1) % TX_CAP;
  }
  return k;
}

uint32_t pil_uart_pending(pil_t* p) { return (p->rx_head + RX_CAP - p->rx_tail) % RX_CAP; }
void pil_set_rx_gap(pil_t* p, uint32_t cycles) { p->rx_gap_cycles = cycles ? cycles : 1; }

// --- pins -------------------------------------------------------------------------------

static void set_pin(avr_irq_t* irq, uint8_t* now, uint8_t v) {
  if (*now == v) return;
  *now = v;
  avr_raise_irq(irq, v);
}

// One encoder count forward or back: quadrature on A and B, the count changing on each
// A edge, B set first so that the A edge sees A == B forward and A != B backward.
static void encoder_edge(pil_t* p, int dir) {
  uint8_t a_new = (uint8_t)!p->enc_a;
  set_pin(p->irq_enc_b, &p->enc_b, dir > 0 ? a_new : (uint8_t)!a_new);
  set_pin(p->irq_enc_a, &p->enc_a, a_new);
  p->enc_count += dir;
}

// The bridge pins: IN1, IN2, and the ENA duty in 1/65535ths (0..65535) from Timer1.
void pil_pins(pil_t* p, int* in1, int* in2, int* duty16) {
  uint8_t* d = p->avr->data;
  *in1 = (d[R_PORTD] >> 4) & 1;
  *in2 = (d[R_PORTC] >> 6) & 1;
  uint8_t tccr1a = d[R_TCCR1A], tccr1b = d[R_TCCR1B];
  uint8_t com = (tccr1a >> 6) & 0x03;  // COM1A1:0
  int pin_high = (d[R_PORTB] >> 5) & 1;
  uint8_t wgm = (uint8_t)((tccr1a & 0x03) | ((tccr1b >> 1) & 0x0C));
  uint32_t top;
  switch (wgm) {
    case 1: case 5: top = 0xFF; break;
    case 2: case 6: top = 0x1FF; break;
    case 3: case 7: top = 0x3FF; break;
    case 8: case 10: case 14: top = (uint32_t)(d[R_ICR1L] | (d[R_ICR1H] << 8)); break;
    default: top = 0; break;  // normal/CTC modes: no PWM from the compare unit
  }
  int clock_on = (tccr1b & 0x07) != 0;
  if (com == 2 && top && clock_on) {
    uint32_t ocr = (uint32_t)(d[R_OCR1AL] | (d[R_OCR1AH] << 8));
    if (ocr > top) ocr = top;
    *duty16 = (int)(ocr * 65535u / top);
  } else if (com == 3 && top && clock_on) {  // inverting
    uint32_t ocr = (uint32_t)(d[R_OCR1AL] | (d[R_OCR1AH] << 8));
    if (ocr > top) ocr = top;
    *duty16 = (int)((top - ocr) * 65535u / top);
  } else {
    *duty16 = pin_high ? 65535 : 0;  // the pin is a plain output
  }
}

// --- EEPROM -----------------------------------------------------------------------------

int pil_eeprom_get(pil_t* p, uint8_t* out, int n) {
  avr_eeprom_desc_t desc = {.ee = out, .offset = 0, .size = (uint32_t)n};
  return avr_ioctl(p->avr, AVR_IOCTL_EEPROM_GET, &desc);
}

int pil_eeprom_set(pil_t* p, const uint8_t* in, int n) {
  avr_eeprom_desc_t desc = {.ee = (uint8_t*)in, .offset = 0, .size = (uint32_t)n};
  return avr_ioctl(p->avr, AVR_IOCTL_EEPROM_SET, &desc);
}

// --- life cycle -------------------------------------------------------------------------

static void wire(pil_t* p) {
  avr_t* avr = p->avr;
  avr_irq_t* twi_out = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT);
  static const char* names[1] = {"32<gy80.in"};
  avr_irq_t* mine = avr_alloc_irq(&avr->irq_pool, 0, 1, names);
  avr_connect_irq(twi_out, mine);
  avr_irq_register_notify(mine, twi_hook, p);

  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('1'), &flags);
  flags &= ~(uint32_t)AVR_UART_FLAG_STDIO;
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('1'), &flags);
  p->irq_uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_INPUT);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_OUTPUT),
                          uart_out_hook, p);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_OUT_XON),
                          uart_xon_hook, p);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_OUT_XOFF),
                          uart_xoff_hook, p);

  p->irq_enc_a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('E'), 6);
  p->irq_enc_b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2);
}

static void drive_inputs(pil_t* p) {
  // Pull-ups on the encoder pins: levels as the encoder holds them.
  avr_raise_irq(p->irq_enc_a, p->enc_a);
  avr_raise_irq(p->irq_enc_b, p->enc_b);
}

pil_t* pil_new(const char* elf_path) {
  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  if (elf_read_firmware(elf_path, &fw) != 0) return NULL;
  avr_t* avr = avr_make_mcu_by_name("atmega32u4");
  if (!avr) return NULL;
  avr_init(avr);
  avr->log = 0;
  avr_load_firmware(avr, &fw);
  avr->frequency = F_CPU;
  pil_t* p = (pil_t*)calloc(1, sizeof(pil_t));
  p->avr = avr;
  chip_defaults(p);
  wire(p);
  p->uart_xon = 1;
  p->rx_gap_cycles = (uint32_t)(F_CPU / 11520);  // 115,200 baud's byte rate by default
  p->work_cap = 1u << 20;
  p->work_log = (uint32_t*)calloc(p->work_cap, sizeof(uint32_t));
  p->proto_log = (uint32_t*)calloc(p->work_cap, sizeof(uint32_t));
  p->link_log = (uint32_t*)calloc(p->work_cap, sizeof(uint32_t));
  drive_inputs(p);
  return p;
}

// An emulated power cycle: the core resets (RAM, registers, peripherals), the chips on
// the bus go back to their power-on registers, the EEPROM keeps its bytes.
void pil_reset(pil_t* p) {
  uint8_t ee[EEPROM_SIZE];
  pil_eeprom_get(p, ee, EEPROM_SIZE);
  avr_reset(p->avr);
  pil_eeprom_set(p, ee, EEPROM_SIZE);
  chip_defaults(p);
  p->in_period = p->in_proto = 0;
  p->proto_accum = 0;
  drive_inputs(p);
}

void pil_free(pil_t* p) {
  if (!p) return;
  avr_terminate(p->avr);
  free(p->work_log);
  free(p->proto_log);
  free(p->link_log);
  free(p->profile);
  free(p);
}

// Cycles spent at each flash word (16,384 of them), counted while on; read and cleared.
void pil_profile(pil_t* p, int on, uint32_t* out) {
  if (out && p->profile) memcpy(out, p->profile, 16384 * sizeof(uint32_t));
  free(p->profile);
  p->profile = on ? (uint32_t*)calloc(16384, sizeof(uint32_t)) : NULL;
}

// The AVR's data space (registers, I/O, SRAM), read or written as a debugger would.
void pil_ram(pil_t* p, uint32_t addr, uint8_t* buf, uint32_t n, int write) {
  uint32_t end = p->avr->ramend + 1u;
  for (uint32_t i = 0; i < n && addr + i < end; ++i) {
    if (write) p->avr->data[addr + i] = buf[i];
    else buf[i] = p->avr->data[addr + i];
  }
}

uint64_t pil_cycles(pil_t* p) { return p->avr->cycle; }
int pil_state(pil_t* p) { return p->avr->state; }
int32_t pil_encoder(pil_t* p) { return p->enc_count; }
void pil_set_encoder(pil_t* p, int32_t count) { p->enc_count = count; }

// Code addresses (byte addresses) whose entry is timed. A control period's work runs from
// the entry of `start_pc` (the sensor read) to the next entry of `end_pc` (the loop's
// next poll of the host link); the protocol's, from the entry of `byte_pc` (a byte read
// outside a period) to the next entry of `byte_end_pc` (the loop's look at the clock once
// the bytes are handled). Each period logs its own cycles and the protocol cycles since
// the period before.
void pil_marks(pil_t* p, uint32_t start_pc, uint32_t end_pc, uint32_t byte_pc, uint32_t byte_end_pc) {
  p->mark_pc[0] = start_pc;
  p->mark_pc[1] = end_pc;
  p->mark_pc[2] = byte_pc;
  p->mark_pc[3] = byte_end_pc;
  p->n_marks = 4;
  p->work_n = 0;
}

void pil_link_ranges(pil_t* p, const uint32_t* lo, const uint32_t* hi, uint32_t n) {
  p->n_link = n > 16 ? 16 : n;
  for (uint32_t i = 0; i < p->n_link; ++i) { p->link_lo[i] = lo[i]; p->link_hi[i] = hi[i]; }
}

void pil_work_clear(pil_t* p) {
  p->work_n = 0;
  p->proto_accum = p->link_accum = 0;
  p->in_proto = p->in_period = 0;
}

uint32_t pil_work(pil_t* p, uint32_t* work, uint32_t* proto, uint32_t* link, uint32_t max) {
  uint32_t n = p->work_n < max ? p->work_n : max;
  memcpy(work, p->work_log, n * sizeof(uint32_t));
  memcpy(proto, p->proto_log, n * sizeof(uint32_t));
  memcpy(link, p->link_log, n * sizeof(uint32_t));
  p->work_n = 0;
  return n;
}

static inline void on_pc(pil_t* p, uint32_t pc) {
  uint64_t now = p->avr->cycle;
  if (pc == p->mark_pc[0]) {
    if (!p->in_period) { p->in_period = 1; p->period_start = now; }
  } else if (pc == p->mark_pc[1]) {
    if (p->in_period) {
      p->in_period = 0;
      if (p->work_n < p->work_cap) {
        p->work_log[p->work_n] = (uint32_t)(now - p->period_start);
        p->proto_log[p->work_n] = (uint32_t)p->proto_accum;
        p->link_log[p->work_n] = (uint32_t)p->link_accum;
        ++p->work_n;
      }
      p->proto_accum = 0;
      p->link_accum = 0;
    }
  } else if (pc == p->mark_pc[2]) {
    if (!p->in_proto && !p->in_period) { p->in_proto = 1; p->proto_start = now; }
  } else if (pc == p->mark_pc[3]) {
    if (p->in_proto) { p->proto_accum += now - p->proto_start; p->in_proto = 0; }
  }
}

// Run `cycles` AVR cycles. The encoder moves to `encoder_target`, its edges spread evenly
// over the step; queued host bytes go to the USART at their pace. Returns the core's state
// (avr_t's cpu_Running etc.; crashed or done means the firmware stopped).
int pil_step(pil_t* p, uint32_t cycles, int32_t encoder_target) {
  avr_t* avr = p->avr;
  uint64_t start = avr->cycle, end = start + cycles;
  int32_t delta = encoder_target - p->enc_count;
  uint32_t n_edges = (uint32_t)(delta < 0 ? -delta : delta);
  int dir = delta < 0 ? -1 : 1;
  uint64_t gap = n_edges ? cycles / (n_edges + 1) : 0;
  uint64_t next_edge = start + gap;
  int marks = p->n_marks > 0;
  while (avr->cycle < end) {
    if (n_edges && avr->cycle >= next_edge) {
      encoder_edge(p, dir);
      --n_edges;
      next_edge += gap;
    }
    if (p->rx_tail != p->rx_head && p->uart_xon && avr->cycle >= p->rx_next_cycle) {
      avr_raise_irq(p->irq_uart_in, p->rx_q[p->rx_tail]);
      p->rx_tail = (p->rx_tail + 1) % RX_CAP;
      p->rx_next_cycle = avr->cycle + p->rx_gap_cycles;
    }
    uint32_t pc_before = avr->pc;
    uint64_t c_before = avr->cycle;
    int state = avr_run(avr);
    if (state == cpu_Done || state == cpu_Crashed) return state;
    if (p->in_period || p->in_proto) {
      uint32_t spent = (uint32_t)(avr->cycle - c_before);
      if (p->profile) p->profile[(pc_before >> 1) & 0x3FFF] += spent;
      for (uint32_t i = 0; i < p->n_link; ++i)
        if (pc_before >= p->link_lo[i] && pc_before < p->link_hi[i]) { p->link_accum += spent; break; }
    }
    if (marks) on_pc(p, avr->pc);
  }
  while (n_edges) { encoder_edge(p, dir); --n_edges; }
  return avr->state;
}
