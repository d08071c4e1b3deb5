// The robot behind the serial protocol (docs/protocol.md): parameters in RAM, the
// command handler, modes (stop / tune / passthrough), the heartbeat watchdog, telemetry
// and the calibration procedures. Plain C++; the sketch supplies the I/O.
#pragma once
#include <stdint.h>

#include "brain.h"
#include "limits.h"

namespace bikelab {

static const uint8_t kMaxLine = 120;  // bytes, CRC and newline included
static const char kFirmwareVersion[] = "0.2.0";
static const uint8_t kProtocol = 2;     // HELLO s 2; READY proto=2
static const uint8_t kRemembered = 2;   // answers kept for repeated requests (+ the last COMMIT)
static const uint8_t kAnswerMax = 72;   // bytes of a remembered answer's body (longer: run again)

// What the robot needs from its board: a way to send bytes, and its EEPROM.
class Io {
 public:
  virtual void write(const char* data, uint8_t n) = 0;
  virtual void eeprom_read(uint16_t addr, void* dst, uint16_t n) = 0;
  virtual void eeprom_write(uint16_t addr, const void* src, uint16_t n) = 0;

 protected:
  ~Io() {}  // never deleted through this interface (no heap on the robot)
};

struct Counters {
  uint16_t rx, crc, lng, bad, nak, wdt, cut, txdrop, over, dup;  // STAT's order
};

// An answer kept so that a repeated request (same seq, same CRC) gets it again.
struct Answer {
  uint16_t seq, crc;
  uint8_t n;
  char body[kAnswerMax];
};

enum Mode : uint8_t { MODE_STOP = 0, MODE_TUNE = 1, MODE_PASS = 2 };

class Robot {
 public:
  explicit Robot(Io* io) : values(), brain(values), io_(io) {}

  // At boot: values and accelerometer calibration from EEPROM (defaults if blank or
  // corrupt), the boot counter bumped. The sketch then measures the gyro bias and calls
  // ready().
  void begin();
  void ready();

  // Bytes from the host, one at a time; whole lines are checked and acted on.
  void feed(uint8_t byte, uint32_t now_ms);

  // One control period: returns the pins to write, and sends TEL / RAW / EVT.
  BridgeCommand tick(const RawSample& s, uint32_t now_ms);

  // Gyro bias at boot: fed still samples by the sketch.
  void gyro_bias_from_sum(const int32_t sum[3], uint16_t n);
  uint16_t gyro_calibration_samples() const;

  float values[BIKELAB_N_PARAMS];
  Brain brain;
  Counters counters;
  Mode mode;
  uint16_t boot_id;
  uint32_t values_hash() const { return hash_; }
  // Call after writing values[] directly (the requests that write them call it).
  void values_changed() { hash_ = hash_of(values); }

 private:
  void handle_line(char* line, uint8_t n, uint32_t now_ms);
  void handle(uint16_t seq, uint8_t v, char* verb, char** args, uint8_t nargs, uint32_t now_ms);
  void cmd_set(uint16_t seq, char** args, uint8_t nargs, float* into, bool put);
  void cmd_cal(uint16_t seq, char** args, uint8_t nargs);
  void send_param(const char* verb, uint16_t seq, uint8_t i);
  void nak_param(uint16_t seq, uint8_t i, const char* reason, const char* lo_override,
                 const char* hi_override, const float* from);
  void send_ready(uint16_t seq);
  void defaults();
  void save();
  uint8_t load(bool apply);
  int find_param(const char* name) const;
  static uint32_t hash_of(const float* v);
  void add_hex32(uint32_t v);
  void ack_hash(uint16_t seq, const char* what_P, bool changed);
  void progress();
  bool conflict(uint16_t seq, const float* v, uint8_t i, float x);
  void choice_name(char* out, uint8_t i, uint8_t k) const;
  int find_choice(uint8_t i, const char* name) const;

  // Output: a body is built in tx_, then framed with its CRC.
  void begin_line(const char* verb, uint16_t seq);
  void add(const char* s);
  void add_P(const char* s);
  void add_num(float v);
  void word(const char* s);  // " " and s
  void word_P(const char* s);
  void word_int(int32_t v);
  void word_num(float v);
  void words(const float* v, uint8_t n);
  void word_hex32(uint32_t v);
  void word_value(uint8_t i, float v);
  void add_int(int32_t v);
  void end_line();
  void resend(const Answer& a);
  void nak_P(uint16_t seq, const char* text_P);
  void open_P(const char* verb, uint16_t seq, const char* text_P);  // VERB seq <text>
  void ack_P(uint16_t seq, const char* text_P);
  void event_P(const char* text_P);  // EVT cycle <text> (the caller ends the line)                     // ACK seq <text>
  void nak_word(uint16_t seq, const char* w, const char* text_P);   // NAK seq w<text>  // NAK seq <text>, counted

  Io* io_;
  char rx_[kMaxLine];
  uint8_t rx_len_;
  bool rx_overflow_;
  char tx_[kMaxLine + 8];
  uint8_t tx_len_;

  uint32_t last_host_ms_;
  bool wdt_tripped_;
  bool late_sent_;
  uint16_t late_;
  uint32_t last_tick_ms_, window_ms_;
  uint16_t window_ticks_, loop_hz_;
  bool hello_, dirty_, txn_;
  uint8_t ee_;  // why the EEPROM image was not used (0: it was)
  uint32_t hash_;  // of the values in force, kept current (HB sends it 10 times a second)
  float staged_[BIKELAB_N_PARAMS];
  uint32_t staged_mask_;
  uint16_t begin_seq_, begin_crc_;
  Answer answers_[kRemembered + 1];  // the last is the last COMMIT's
  uint8_t answer_next_;
  Answer* recording_;  // where end_line keeps the answer being sent
  BridgeCommand pass_cmd_;
  uint16_t cycle_;
  uint8_t tel_every_, tel_phase_;  // TEL every tel_every_ periods; cycle_ % tel_every_
  // A TEL line is made in two periods (tick): the first keeps what the line says and writes
  // its lean and rate into tel_text_, the second writes the rest and sends it.
  bool heard_;      // a host line handled since the last period
  bool tel_want_;   // a line has fallen due
  bool tel_waited_; // the step under way waited one period already (for a host line)
  uint8_t tel_stage_;  // 0: no line under way; 1: its first half done
  uint16_t tel_cycle_;
  uint32_t tel_ms_;
  float tel_wheel_, tel_torque_;
  BridgeCommand tel_cmd_;
  bool tel_armed_;
  uint8_t tel_mode_;
  char tel_text_[2 * 13 + 1];  // " lean rate": a number is at most 12 characters
  bool was_armed_;

  // Calibration in progress: 0 none, 1 gyro, 2 accel position.
  uint8_t cal_kind_;
  uint8_t cal_pos_;
  uint16_t cal_seq_, cal_crc_, cal_left_, cal_n_;
  int32_t cal_sum_[3];
  float acc_pos_[6][3];
  uint8_t acc_have_;
};

}  // namespace bikelab
