// Bike Lab firmware for the design document's robot: Arduino Micro (ATmega32U4), GY-80
// on I²C (ADXL345 0x53, L3G4200D 0x69, HMC5883L 0x1E), an L298 driving the
// reaction-wheel motor (channel A) and the drive motor (channel B), and the wheel
// motor's Hall encoder.
//
// The loop runs at 200 Hz: read the IMU and the encoder, let the core decide (tune mode:
// its own brain; passthrough: the host's command, under the watchdog; stop), write the
// L298 with direction changes only through zero duty, and answer the host.
// Everything but the pins and the buses is in ../core (plain C++, tested on the host).
#include <Arduino.h>
#include <Wire.h>
#include <avr/eeprom.h>

#include "brain.h"
#include "robot.h"

using namespace bikelab;

// Pins (Arduino numbering; the ports of the ATmega32U4 in brackets, written directly: the
// Arduino core's pinMode/digitalWrite/analogWrite look each pin up in tables, ~100 cycles a
// write and ~500 B of flash). D2/D3 are SDA/SCL on the Micro; D7 and D0 carry the encoder.
//   D9  (PB5, OC1A)  L298 ENA: PWM duty of the reaction-wheel motor, Timer1 (8-bit phase-
//                    correct PWM, as the core's init() sets it up for analogWrite)
//   D4  (PD4)        L298 IN1
//   D5  (PC6)        L298 IN2
//   D10 (PB6)        L298 ENB: the drive motor, held low (free-run)
//   D11 (PB7), D12 (PD6)  L298 IN3, IN4: low
//   D7  (PE6, INT6)  encoder A
//   D0  (PD2)        encoder B, read in the interrupt for the direction

static const uint8_t ADXL345 = 0x53, L3G4200D = 0x69, HMC5883L = 0x1E;

// The host link. The Micro's Serial is its native USB port (the baud rate is ignored).
// BIKELAB_PIL (firmware/build.sh --pil) moves the protocol to the ATmega32U4's USART1 on
// D0/D1, at 1 Mbaud (UBRR 1 with U2X: exact at 16 MHz), because the AVR emulator that
// runs this binary models the USART but not the USB controller. Nothing else in the binary
// changes.
#ifdef BIKELAB_PIL
// USART1, interrupt-driven both ways (this driver instead of the Arduino core's Serial1,
// whose write costs ~90 cycles a byte and blocks once its 64-byte buffer is full). A line
// is copied into a 96-byte ring in one go (a TEL line or a heartbeat's answer fits, and
// the ring has drained by the next period), as the Micro's USB driver copies it into its
// endpoint's memory, and the transmit interrupt sends it a byte at a time (10 µs) while
// the loop goes on.
static const uint8_t TX_SIZE = 96, RX_MASK = 63;
static uint8_t tx_ring[TX_SIZE], rx_ring[RX_MASK + 1];
static inline uint8_t tx_next(uint8_t i) { return (uint8_t)(i + 1 == TX_SIZE ? 0 : i + 1); }
static volatile uint8_t tx_head, tx_tail, rx_head, rx_tail;

ISR(USART1_RX_vect) {
  uint8_t c = UDR1, h = rx_head, next = (uint8_t)((h + 1) & RX_MASK);
  if (next != rx_tail) { rx_ring[h] = c; rx_head = next; }  // full: the byte is lost
}

ISR(USART1_UDRE_vect) {
  uint8_t t = tx_tail;
  if (t == tx_head) { UCSR1B &= (uint8_t)~_BV(UDRIE1); return; }
  UDR1 = tx_ring[t];
  tx_tail = tx_next(t);
}

static void host_begin() {
  UCSR1A = _BV(U2X1);
  UBRR1 = 1;                                    // 16 MHz / (8 · (1 + 1)) = 1 Mbaud
  UCSR1C = _BV(UCSZ11) | _BV(UCSZ10);           // 8N1
  UCSR1B = _BV(RXEN1) | _BV(TXEN1) | _BV(RXCIE1);
}

static void tx_publish(uint8_t head) {  // the bytes up to head are the interrupt's to send
  uint8_t sreg = SREG;
  cli();
  tx_head = head;
  UCSR1B |= _BV(UDRIE1);
  SREG = sreg;
}

__attribute__((noinline)) static void host_write(const char* data, uint8_t n) {
  uint8_t h = tx_head;
  while (n--) {
    uint8_t next = tx_next(h);
    if (next == tx_tail) {  // full (a long answer such as LIST): wait for room
      tx_publish(h);
      while (next == tx_tail) {}
    }
    tx_ring[h] = (uint8_t)*data++;
    h = next;
  }
  tx_publish(h);
}

__attribute__((noinline)) static bool host_available() { return rx_head != rx_tail; }

__attribute__((noinline)) static uint8_t host_read() {
  uint8_t t = rx_tail, c = rx_ring[t];
  rx_tail = (uint8_t)((t + 1) & RX_MASK);
  return c;
}
#else
static void host_begin() { Serial.begin(115200UL); }
static void host_write(const char* data, uint8_t n) { Serial.write((const uint8_t*)data, n); }
static bool host_available() { return Serial.available() > 0; }
static uint8_t host_read() { return (uint8_t)Serial.read(); }
#endif
static const uint32_t PERIOD_US = 1000000UL / BIKELAB_RATE_HZ;

class BoardIo : public Io {
 public:
  void write(const char* data, uint8_t n) override { host_write(data, n); }
  void eeprom_read(uint16_t addr, void* dst, uint16_t n) override {
    eeprom_read_block(dst, (const void*)addr, n);
  }
  void eeprom_write(uint16_t addr, const void* src, uint16_t n) override {
    eeprom_update_block(src, (void*)addr, n);
  }
};

static BoardIo io;
static Robot robot(&io);
static BridgeCommand pins_now = {0, 0, 0};
static volatile int32_t encoder_count = 0;

// INT6 (D7, the encoder's A) on either edge. The pins are read from their ports (A: PE6,
// B: PD2) and the vector is the sketch's own: attachInterrupt's dispatch and digitalRead
// cost ~200 cycles an edge and ~430 B of flash for the five vectors it fills.
ISR(INT6_vect) {
  // Quadrature, counting the A edges: B tells the direction.
  bool a = (PINE & _BV(PE6)) != 0, b = (PIND & _BV(PD2)) != 0;
  encoder_count += (a == b) ? 1 : -1;
}

static void write_reg(uint8_t dev, uint8_t reg, uint8_t value) {
  Wire.beginTransmission(dev);
  Wire.write(reg);
  Wire.write(value);
  Wire.endTransmission();
}

// Six bytes from reg; false if the device did not answer (the reading keeps its last value).
static bool read6(uint8_t dev, uint8_t reg, uint8_t out[6]) {
  Wire.beginTransmission(dev);
  Wire.write(reg);
  if (Wire.endTransmission(false) != 0) return false;
  if (Wire.requestFrom(dev, (uint8_t)6) != 6) return false;
  for (uint8_t i = 0; i < 6; ++i) out[i] = Wire.read();
  return true;
}

static void imu_begin() {
  Wire.begin();
  Wire.setClock(400000);
  write_reg(ADXL345, 0x2D, 0x08);  // POWER_CTL: measure
  write_reg(ADXL345, 0x31, 0x08);  // DATA_FORMAT: full resolution, ±2 g (256 LSB/g)
  write_reg(ADXL345, 0x2C, 0x0B);  // BW_RATE: 200 Hz
  write_reg(L3G4200D, 0x20, 0x9F); // CTRL_REG1: 400 Hz, all axes on
  write_reg(L3G4200D, 0x23, 0x00); // CTRL_REG4: ±250 dps (8.75 mdps/digit)
  write_reg(HMC5883L, 0x00, 0x18); // CRA: 75 Hz
  write_reg(HMC5883L, 0x01, 0x20); // CRB: ±1.3 Ga (1090 LSB/gauss)
  write_reg(HMC5883L, 0x02, 0x00); // continuous measurement
}

static void read_sample(RawSample& s) {
  uint8_t b[6];
  if (read6(ADXL345, 0x32, b))  // little-endian x, y, z
    for (uint8_t k = 0; k < 3; ++k) s.accel[k] = (int16_t)(b[2 * k] | (b[2 * k + 1] << 8));
  if (read6(L3G4200D, 0x28 | 0x80, b))  // auto-increment, little-endian x, y, z
    for (uint8_t k = 0; k < 3; ++k) s.gyro[k] = (int16_t)(b[2 * k] | (b[2 * k + 1] << 8));
  if (read6(HMC5883L, 0x03, b))  // big-endian, register order x, z, y
    for (uint8_t k = 0; k < 3; ++k) s.mag[k] = (int16_t)((b[2 * k] << 8) | b[2 * k + 1]);
  noInterrupts();
  s.encoder = encoder_count;
  interrupts();
}

// The document's S1-S4 table through the L298's pins; the duty drops to zero before
// IN1/IN2 change (bridge_writes orders the writes).
// ENA's duty as analogWrite(9, value) sets it: 0 and 255 as a plain pin level with the PWM
// output off, anything between as OCR1A with OC1A on.
static void set_duty(uint8_t value) {
  if (value == 0 || value == 255) {
    TCCR1A &= (uint8_t)~_BV(COM1A1);
    if (value) PORTB |= _BV(PB5); else PORTB &= (uint8_t)~_BV(PB5);
  } else {
    OCR1A = value;
    TCCR1A |= _BV(COM1A1);
  }
}

static void apply(BridgeCommand next) {
  PinWrite w[4];
  uint8_t n = bridge_writes(pins_now, next, w);
  for (uint8_t k = 0; k < n; ++k) {
    if (w[k].pin == 0) set_duty(w[k].value);
    else if (w[k].pin == 1) { if (w[k].value) PORTD |= _BV(PD4); else PORTD &= (uint8_t)~_BV(PD4); }
    else if (w[k].value) PORTC |= _BV(PC6); else PORTC &= (uint8_t)~_BV(PC6);
  }
  pins_now = next;
}

void setup() {
  // Outputs, all low: ENA (and its PWM off), IN1, IN2, ENB (drive motor: free-run), IN3, IN4.
  TCCR1A &= (uint8_t)~(_BV(COM1A1) | _BV(COM1B1));
  PORTB &= (uint8_t)~(_BV(PB5) | _BV(PB6) | _BV(PB7));
  PORTC &= (uint8_t)~_BV(PC6);
  PORTD &= (uint8_t)~(_BV(PD4) | _BV(PD6));
  DDRB |= _BV(PB5) | _BV(PB6) | _BV(PB7);
  DDRC |= _BV(PC6);
  DDRD |= _BV(PD4) | _BV(PD6);
  // The encoder's inputs with their pull-ups; INT6 on either edge of A.
  DDRE &= (uint8_t)~_BV(PE6);
  PORTE |= _BV(PE6);
  DDRD &= (uint8_t)~_BV(PD2);
  PORTD |= _BV(PD2);
  EICRB = (uint8_t)((EICRB & ~(_BV(ISC61) | _BV(ISC60))) | _BV(ISC60));
  EIFR = _BV(INTF6);
  EIMSK |= _BV(INT6);
  host_begin();
  imu_begin();
  robot.begin();

  // Gyro bias at boot, with the robot held still (estimator.gyro_calibration_s).
  int32_t sum[3] = {0, 0, 0};
  uint16_t n = robot.gyro_calibration_samples();
  RawSample s = {};
  uint32_t next = micros();
  for (uint16_t i = 0; i < n; ++i) {
    while ((int32_t)(micros() - next) < 0) {}
    next += PERIOD_US;
    read_sample(s);
    for (uint8_t k = 0; k < 3; ++k) sum[k] += s.gyro[k];
  }
  robot.gyro_bias_from_sum(sum, n);
  robot.ready();
}

void loop() {
  static uint32_t next = micros();
  static RawSample s = {};
  while (host_available()) robot.feed(host_read(), millis());
  if ((int32_t)(micros() - next) < 0) return;
  next += PERIOD_US;
  if ((int32_t)(micros() - next) > (int32_t)PERIOD_US) next = micros() + PERIOD_US;  // overrun: skip ahead
  read_sample(s);
  apply(robot.tick(s, millis()));
}
