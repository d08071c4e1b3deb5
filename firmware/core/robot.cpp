#include "robot.h"

#include <math.h>
#include <string.h>

#include "wire.h"

namespace bikelab {

static const uint16_t kMagic = 0xB1CE;
static const uint16_t kBootAddr = 0;
static const uint16_t kStoreAddr = 4;
static const uint8_t kMaxArgs = 6;
static const uint8_t kTelMaxHz = 100;
static const uint16_t kAccelCalSamples = 100;
static const char kPositions[6][7] = {"x_up", "x_down", "y_up", "y_down", "z_up", "z_down"};
static const char kModes[3][5] = {"stop", "tune", "pass"};

struct Stored {
  uint16_t magic;
  char schema[8];
  float values[BIKELAB_N_PARAMS];
  float accel_sensitivity[3];
  float accel_bias[3];
  uint16_t crc;
};

static ParamSpec spec(uint8_t i) {
  ParamSpec s;
  memcpy_P(&s, &PARAM_SPECS[i], sizeof s);
  return s;
}

// --- output -----------------------------------------------------------------------------

void Robot::begin_line(const char* verb, uint16_t seq) {
  tx_len_ = 0;
  add(verb);
  add(" ");
  add_int(seq);
}

void Robot::add(const char* s) {
  while (*s && tx_len_ < kMaxLine - 6) tx_[tx_len_++] = *s++;
}

void Robot::add_P(const char* s) {
  char c;
  while ((c = (char)pgm_read_byte(s++)) != 0 && tx_len_ < kMaxLine - 6) tx_[tx_len_++] = c;
}

void Robot::add_num(float v) {
  char buf[16];
  format_num(buf, v);
  add(buf);
}

void Robot::add_int(int32_t v) {
  char buf[12];
  format_int(buf, v);
  add(buf);
}

void Robot::nak_P(uint16_t seq, const char* text_P) {
  ++counters.nak;
  begin_line("NAK", seq);
  add(" ");
  add_P(text_P);
  end_line();
}

void Robot::end_line() {
  static const char hex[] = "0123456789ABCDEF";
  uint16_t crc = crc16(tx_, tx_len_);
  tx_[tx_len_++] = '*';
  for (int8_t k = 3; k >= 0; --k) tx_[tx_len_++] = hex[(crc >> (4 * k)) & 0xF];
  tx_[tx_len_++] = '\n';
  io_->write(tx_, tx_len_);
}

// --- parameters -------------------------------------------------------------------------

void Robot::defaults() {
  for (uint8_t i = 0; i < BIKELAB_N_PARAMS; ++i) values[i] = spec(i).def;
  brain.cal.set_nominal();
}

int Robot::find_param(const char* name) const {
  for (uint8_t i = 0; i < BIKELAB_N_PARAMS; ++i)
    if (strcmp_P(name, spec(i).name) == 0) return i;
  return -1;
}

void Robot::choice_name(char* out, uint8_t i, uint8_t k) const {
  ParamSpec s = spec(i);
  const char* p = s.unit;
  uint8_t idx = 0, n = 0;
  char c;
  while ((c = (char)pgm_read_byte(p++)) != 0) {
    if (c == '|') { if (idx == k) break; ++idx; n = 0; continue; }
    if (idx == k && n < 15) out[n++] = c;
  }
  out[n] = 0;
}

int Robot::find_choice(uint8_t i, const char* name) const {
  ParamSpec s = spec(i);
  char buf[16];
  for (uint8_t k = 0; k <= (uint8_t)s.hi; ++k) {
    choice_name(buf, i, k);
    if (strcmp(buf, name) == 0) return k;
  }
  return -1;
}

void Robot::value_text(char* out, uint8_t i) const {
  ParamSpec s = spec(i);
  if (s.kind == KIND_CHOICE) choice_name(out, i, (uint8_t)values[i]);
  else if (s.kind == KIND_INT) format_int(out, (int32_t)values[i]);
  else format_num(out, values[i]);
}

void Robot::send_param(const char* verb, uint16_t seq, uint8_t i) {
  ParamSpec s = spec(i);
  char buf[16];
  begin_line(verb, seq);
  add(" ");
  add_P(s.name);
  add(" ");
  value_text(buf, i);
  add(buf);
  add(" ");
  if (s.kind == KIND_CHOICE) {
    choice_name(buf, i, 0); add(buf); add(" ");
    choice_name(buf, i, (uint8_t)s.hi); add(buf);
  } else if (s.kind == KIND_INT) {
    add_int((int32_t)s.lo); add(" "); add_int((int32_t)s.hi);
  } else {
    add_num(s.lo); add(" "); add_num(s.hi);
  }
  add(" ");
  add_P(s.unit);
  end_line();
}

void Robot::nak_param(uint16_t seq, uint8_t i, const char* reason, const char* lo_override,
                      const char* hi_override) {
  ParamSpec s = spec(i);
  char buf[16];
  ++counters.nak;
  begin_line("NAK", seq);
  add(" "); add_P(s.name); add(" "); add(reason); add(" ");
  if (lo_override) add(lo_override);
  else if (s.kind == KIND_CHOICE) { choice_name(buf, i, 0); add(buf); }
  else if (s.kind == KIND_INT) add_int((int32_t)s.lo);
  else add_num(s.lo);
  add(" ");
  if (hi_override) add(hi_override);
  else if (s.kind == KIND_CHOICE) { choice_name(buf, i, (uint8_t)s.hi); add(buf); }
  else if (s.kind == KIND_INT) add_int((int32_t)s.hi);
  else add_num(s.hi);
  add(" "); add_P(s.unit); add(" ");
  value_text(buf, i);
  add(buf);
  end_line();
}

void Robot::cmd_set(uint16_t seq, char** args, uint8_t nargs) {
  if (nargs != 2) { nak_P(seq, PSTR("SET args")); return; }
  int found = find_param(args[0]);
  if (found < 0) {
    ++counters.nak;
    begin_line("NAK", seq); add(" "); add(args[0]); add_P(PSTR(" unknown")); end_line();
    return;
  }
  uint8_t i = (uint8_t)found;
  ParamSpec s = spec(i);
  float v;
  if (s.kind == KIND_CHOICE) {
    int k = find_choice(i, args[1]);
    if (k < 0) { nak_param(seq, i, "choice", 0, 0); return; }
    v = (float)k;
  } else {
    if (!parse_num(args[1], &v)) { nak_param(seq, i, "value", 0, 0); return; }
    if (s.kind == KIND_INT) {
      if (v != floorf(v)) { nak_param(seq, i, "value", 0, 0); return; }
    } else {
      v = quantize(v);
    }
    if (!(v >= s.lo && v <= s.hi)) { nak_param(seq, i, "range", 0, 0); return; }
  }
  // The one rule that crosses fields: re-arm strictly inside the cutoff.
  char bound[16];
  if (i == P_SAFETY_REARM_DEG && v >= values[P_SAFETY_TILT_CUTOFF_DEG]) {
    format_num(bound, values[P_SAFETY_TILT_CUTOFF_DEG]);
    nak_param(seq, i, "conflict", 0, bound);
    return;
  }
  if (i == P_SAFETY_TILT_CUTOFF_DEG && v <= values[P_SAFETY_REARM_DEG]) {
    format_num(bound, values[P_SAFETY_REARM_DEG]);
    nak_param(seq, i, "conflict", bound, 0);
    return;
  }
  values[i] = v;
  char buf[16];
  begin_line("ACK", seq);
  add(" "); add_P(s.name); add(" ");
  value_text(buf, i);
  add(buf);
  end_line();
}

// --- EEPROM -----------------------------------------------------------------------------

void Robot::save() {
  Stored st;
  st.magic = kMagic;
  memcpy(st.schema, BIKELAB_SCHEMA_ID, 8);
  memcpy(st.values, values, sizeof st.values);
  memcpy(st.accel_sensitivity, brain.cal.accel_sensitivity, sizeof st.accel_sensitivity);
  memcpy(st.accel_bias, brain.cal.accel_bias, sizeof st.accel_bias);
  st.crc = crc16((const char*)&st, sizeof st - sizeof st.crc);
  io_->eeprom_write(kStoreAddr, &st, sizeof st);
}

bool Robot::load() {
  Stored st;
  io_->eeprom_read(kStoreAddr, &st, sizeof st);
  if (st.magic != kMagic || memcmp(st.schema, BIKELAB_SCHEMA_ID, 8) != 0) return false;
  if (crc16((const char*)&st, sizeof st - sizeof st.crc) != st.crc) return false;
  for (uint8_t i = 0; i < BIKELAB_N_PARAMS; ++i) {  // a stored value must still be legal
    ParamSpec s = spec(i);
    if (!(st.values[i] >= s.lo && st.values[i] <= s.hi)) return false;
  }
  memcpy(values, st.values, sizeof st.values);
  memcpy(brain.cal.accel_sensitivity, st.accel_sensitivity, sizeof st.accel_sensitivity);
  memcpy(brain.cal.accel_bias, st.accel_bias, sizeof st.accel_bias);
  return true;
}

// --- life cycle -------------------------------------------------------------------------

void Robot::begin() {
  defaults();
  load();
  io_->eeprom_read(kBootAddr, &boot_id, sizeof boot_id);
  boot_id = (uint16_t)(boot_id + 1);
  if (boot_id == 0) boot_id = 1;
  io_->eeprom_write(kBootAddr, &boot_id, sizeof boot_id);
  memset(&counters, 0, sizeof counters);
  mode = MODE_TUNE;
  rx_len_ = 0;
  rx_overflow_ = false;
  last_host_ms_ = 0;
  wdt_tripped_ = false;
  pass_cmd_ = BridgeCommand{0, 0, 0};
  cycle_ = 0;
  tel_every_ = 0;
  was_armed_ = true;
  cal_kind_ = 0;
  acc_have_ = 0;
  brain.reset();
}

uint16_t Robot::gyro_calibration_samples() const {
  float s = values[P_ESTIMATOR_GYRO_CALIBRATION_S];
  long n = lroundf(s * BIKELAB_RATE_HZ);
  return (uint16_t)(n < 1 ? BIKELAB_RATE_HZ : n);
}

void Robot::gyro_bias_from_sum(const int32_t sum[3], uint16_t n) {
  for (uint8_t k = 0; k < 3; ++k) brain.cal.gyro_bias[k] = (float)sum[k] / (float)n;
}

void Robot::send_ready(uint16_t seq) {
  begin_line("READY", seq);
  add_P(PSTR(" fw=")); add(kFirmwareVersion);
  add(" schema=" BIKELAB_SCHEMA_ID);
  add_P(PSTR(" boot=")); add_int(boot_id);
  add_P(PSTR(" rate=")); add_int(BIKELAB_RATE_HZ);
  add_P(PSTR(" n=")); add_int(BIKELAB_N_PARAMS);
  end_line();
}

void Robot::ready() { send_ready(0); }

// --- input ------------------------------------------------------------------------------

void Robot::feed(uint8_t c, uint32_t now_ms) {
  if (c != '\n') {
    if (rx_overflow_) return;
    if (rx_len_ + 2 > kMaxLine) { rx_overflow_ = true; rx_len_ = 0; return; }
    rx_[rx_len_++] = (char)c;
    return;
  }
  if (rx_overflow_) { ++counters.lng; rx_overflow_ = false; rx_len_ = 0; return; }
  uint8_t n = rx_len_;
  rx_len_ = 0;
  if (n && rx_[n - 1] == '\r') --n;
  if (n == 0) return;
  handle_line(rx_, n, now_ms);
}

static int hexval(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

void Robot::handle_line(char* line, uint8_t n, uint32_t now_ms) {
  if (n < 5 || line[n - 5] != '*') { ++counters.crc; return; }
  uint16_t want = 0;
  for (uint8_t k = n - 4; k < n; ++k) {
    int h = hexval(line[k]);
    if (h < 0) { ++counters.crc; return; }
    want = (uint16_t)((want << 4) | (uint16_t)h);
  }
  uint8_t body = n - 5;
  // The CRC covers every byte before the last '*'; a '*' inside the body is legal but
  // the last one must be the separator (checked above).
  if (crc16(line, body) != want) { ++counters.crc; return; }
  line[body] = 0;
  char* tok[2 + kMaxArgs];
  uint8_t nt = 0;
  char* p = line;
  for (uint8_t k = 0; k < body; ++k) {
    uint8_t ch = (uint8_t)line[k];
    if (ch < 0x20 || ch >= 0x7F) { ++counters.bad; return; }
  }
  while (true) {
    if (nt == 2 + kMaxArgs) { ++counters.bad; return; }
    tok[nt++] = p;
    char* sp = strchr(p, ' ');
    if (!sp) break;
    *sp = 0;
    p = sp + 1;
  }
  for (uint8_t k = 0; k < nt; ++k)
    if (tok[k][0] == 0) { ++counters.bad; return; }
  if (nt < 2) { ++counters.bad; return; }
  for (char* v = tok[0]; *v; ++v)
    if (*v < 'A' || *v > 'Z') { ++counters.bad; return; }
  uint32_t seq = 0;
  uint8_t digits = 0;
  for (char* v = tok[1]; *v; ++v) {
    if (*v < '0' || *v > '9' || ++digits > 5) { ++counters.bad; return; }
    seq = seq * 10 + (uint32_t)(*v - '0');
  }
  if (seq > 0xFFFF) { ++counters.bad; return; }
  ++counters.rx;
  handle((uint16_t)seq, tok[0], tok + 2, (uint8_t)(nt - 2), now_ms);
}

static bool is(const char* a, const char* b) { return strcmp(a, b) == 0; }

void Robot::handle(uint16_t seq, char* verb, char** args, uint8_t nargs, uint32_t now_ms) {
  if (is(verb, "HELLO")) { send_ready(seq); return; }
  if (is(verb, "GET")) {
    int i = nargs == 1 ? find_param(args[0]) : -2;
    if (i >= 0) { send_param("VAL", seq, (uint8_t)i); return; }
    ++counters.nak;
    begin_line("NAK", seq);
    if (i == -2) add_P(PSTR(" GET args")); else { add(" "); add(args[0]); add_P(PSTR(" unknown")); }
    end_line();
    return;
  }
  if (is(verb, "SET")) { cmd_set(seq, args, nargs); return; }
  if (is(verb, "LIST")) {
    for (uint8_t i = 0; i < BIKELAB_N_PARAMS; ++i) send_param("PAR", seq, i);
    begin_line("END", seq); add_P(PSTR(" LIST ")); add_int(BIKELAB_N_PARAMS); end_line();
    return;
  }
  if (is(verb, "SAVE")) {
    save();
    begin_line("ACK", seq); add_P(PSTR(" SAVE ")); add_int(BIKELAB_N_PARAMS); end_line();
    return;
  }
  if (is(verb, "STOP")) {  // always accepted
    mode = MODE_STOP;
    begin_line("ACK", seq); add_P(PSTR(" STOP")); end_line();
    return;
  }
  if (is(verb, "MODE")) {
    int m = -1;
    for (uint8_t k = 0; k < 3 && nargs == 1; ++k) if (is(args[0], kModes[k])) m = k;
    if (m < 0) {
      nak_P(seq, PSTR("MODE choice stop pass stop|tune|pass"));
      return;
    }
    if (m == MODE_PASS) { last_host_ms_ = now_ms; wdt_tripped_ = false; pass_cmd_ = brain.stop_command(); }
    if (m == MODE_TUNE && mode != MODE_TUNE) brain.reset();
    mode = (Mode)m;
    begin_line("ACK", seq); add_P(PSTR(" MODE ")); add(kModes[m]); end_line();
    return;
  }
  if (is(verb, "HB")) {
    last_host_ms_ = now_ms;
    begin_line("ACK", seq);
    add_P(PSTR(" HB boot=")); add_int(boot_id);
    add_P(PSTR(" up=")); add_int((int32_t)now_ms);
    add_P(PSTR(" mode=")); add(kModes[mode]);
    end_line();
    return;
  }
  if (is(verb, "TEL")) {
    float rate;
    if (nargs != 1 || !parse_num(args[0], &rate) || rate < 0 || rate > kTelMaxHz) {
      nak_P(seq, PSTR("TEL range 0 100 Hz"));
      return;
    }
    tel_every_ = rate == 0 ? 0 : (uint8_t)lroundf((float)BIKELAB_RATE_HZ / rate);
    if (rate != 0 && tel_every_ == 0) tel_every_ = 1;
    begin_line("ACK", seq); add_P(PSTR(" TEL "));
    add_num(tel_every_ ? (float)BIKELAB_RATE_HZ / (float)tel_every_ : 0.0f);
    end_line();
    return;
  }
  if (is(verb, "STAT")) {
    begin_line("STAT", seq);
    add_P(PSTR(" rx=")); add_int(counters.rx); add_P(PSTR(" crc=")); add_int(counters.crc);
    add_P(PSTR(" long=")); add_int(counters.lng); add_P(PSTR(" bad=")); add_int(counters.bad);
    add_P(PSTR(" nak=")); add_int(counters.nak); add_P(PSTR(" wdt=")); add_int(counters.wdt);
    add_P(PSTR(" cut=")); add_int(counters.cut); add_P(PSTR(" txdrop=0"));
    end_line();
    return;
  }
  if (is(verb, "C")) {
    float f[3];
    bool ok = nargs == 3;
    for (uint8_t k = 0; ok && k < 3; ++k) ok = parse_num(args[k], &f[k]) && f[k] == floorf(f[k]);
    if (!ok) { nak_P(seq, PSTR("C args")); return; }
    if ((f[0] != 0 && f[0] != 1) || (f[1] != 0 && f[1] != 1) || f[2] < 0 || f[2] > 255) {
      nak_P(seq, PSTR("C range 0 255 PWM")); return;
    }
    if (mode != MODE_PASS) { nak_P(seq, PSTR("C mode")); return; }
    uint8_t pwm = (uint8_t)f[2], mp = brain.max_pwm();
    pass_cmd_ = BridgeCommand{(uint8_t)f[0], (uint8_t)f[1], pwm > mp ? mp : pwm};  // output clamp
    last_host_ms_ = now_ms;
    wdt_tripped_ = false;
    return;
  }
  if (is(verb, "CAL")) {
    if (nargs == 1 && is(args[0], "SHOW")) {
      begin_line("ACK", seq); add_P(PSTR(" CAL SHOW"));
      for (uint8_t k = 0; k < 3; ++k) { add(" "); add_num(brain.cal.accel_sensitivity[k]); }
      for (uint8_t k = 0; k < 3; ++k) { add(" "); add_num(brain.cal.accel_bias[k]); }
      for (uint8_t k = 0; k < 3; ++k) { add(" "); add_num(brain.cal.gyro_bias[k]); }
      end_line();
      return;
    }
    if (mode != MODE_STOP || cal_kind_) {
      nak_P(seq, cal_kind_ ? PSTR("CAL busy") : PSTR("CAL mode"));
      return;
    }
    if (nargs == 1 && is(args[0], "GYRO")) {
      cal_kind_ = 1;
      cal_n_ = cal_left_ = gyro_calibration_samples();
    } else if (nargs == 2 && is(args[0], "ACC") && is(args[1], "DONE")) {
      if (acc_have_ != 0x3F) { nak_P(seq, PSTR("CAL missing")); return; }
      float sens[3], bias[3];
      for (uint8_t k = 0; k < 3; ++k) {
        float hi = acc_pos_[2 * k][k], lo = acc_pos_[2 * k + 1][k];
        if (!(hi > lo)) { nak_P(seq, PSTR("CAL value")); return; }
        sens[k] = (hi - lo) / 2.0f;  // the document's Sensitivity = (max - min) / 2
        bias[k] = (hi + lo) / 2.0f;  // and Bias = (max + min) / 2
      }
      begin_line("ACK", seq); add_P(PSTR(" CAL ACC"));
      for (uint8_t k = 0; k < 3; ++k) {
        brain.cal.accel_sensitivity[k] = sens[k];
        brain.cal.accel_bias[k] = bias[k];
      }
      for (uint8_t k = 0; k < 3; ++k) { add(" "); add_num(sens[k]); }
      for (uint8_t k = 0; k < 3; ++k) { add(" "); add_num(bias[k]); }
      end_line();
      acc_have_ = 0;
      return;
    } else if (nargs == 2 && is(args[0], "ACC")) {
      int pos = -1;
      for (uint8_t k = 0; k < 6; ++k) if (is(args[1], kPositions[k])) pos = k;
      if (pos < 0) { nak_P(seq, PSTR("CAL args")); return; }
      cal_kind_ = 2;
      cal_pos_ = (uint8_t)pos;
      cal_n_ = cal_left_ = kAccelCalSamples;
    } else {
      nak_P(seq, PSTR("CAL args"));
      return;
    }
    cal_seq_ = seq;
    cal_sum_[0] = cal_sum_[1] = cal_sum_[2] = 0;
    return;  // answered when the samples are in (see tick)
  }
  ++counters.nak;
  begin_line("NAK", seq); add(" "); add(verb); add_P(PSTR(" verb")); end_line();
}

// --- the loop ---------------------------------------------------------------------------

BridgeCommand Robot::tick(const RawSample& s, uint32_t now_ms) {
  ++cycle_;
  if (cal_kind_) {
    const int16_t* src = cal_kind_ == 1 ? s.gyro : s.accel;
    for (uint8_t k = 0; k < 3; ++k) cal_sum_[k] += src[k];
    if (--cal_left_ == 0) {
      begin_line("ACK", cal_seq_);
      if (cal_kind_ == 1) {
        gyro_bias_from_sum(cal_sum_, cal_n_);
        add_P(PSTR(" CAL GYRO"));
        for (uint8_t k = 0; k < 3; ++k) { add(" "); add_num(brain.cal.gyro_bias[k]); }
      } else {
        add_P(PSTR(" CAL ACC ")); add(kPositions[cal_pos_]);
        for (uint8_t k = 0; k < 3; ++k) {
          acc_pos_[cal_pos_][k] = (float)cal_sum_[k] / (float)cal_n_;
          add(" "); add_num(acc_pos_[cal_pos_][k]);
        }
        acc_have_ |= (uint8_t)(1 << cal_pos_);
      }
      end_line();
      cal_kind_ = 0;
    }
  }
  const float dt = 1.0f / BIKELAB_RATE_HZ;
  BridgeCommand own = brain.update(s, dt);
  bool armed = brain.armed;
  if (was_armed_ && !armed) {
    ++counters.cut;
    begin_line("EVT", cycle_); add_P(PSTR(" CUTOFF")); end_line();
  } else if (armed && !was_armed_) {
    begin_line("EVT", cycle_); add_P(PSTR(" REARM")); end_line();
  }
  was_armed_ = armed;
  if (mode == MODE_PASS && !wdt_tripped_ &&
      (uint32_t)(now_ms - last_host_ms_) > (uint32_t)values[P_FIRMWARE_WATCHDOG_MS]) {
    wdt_tripped_ = true;
    ++counters.wdt;
    begin_line("EVT", cycle_); add_P(PSTR(" WDT")); end_line();
  }
  BridgeCommand cmd;
  if (!armed || mode == MODE_STOP || (mode == MODE_PASS && wdt_tripped_)) cmd = brain.stop_command();
  else if (mode == MODE_PASS) cmd = pass_cmd_;
  else cmd = own;

  if (mode == MODE_PASS) {
    begin_line("RAW", cycle_);
    for (uint8_t k = 0; k < 3; ++k) { add(" "); add_int(s.accel[k]); }
    for (uint8_t k = 0; k < 3; ++k) { add(" "); add_int(s.gyro[k]); }
    for (uint8_t k = 0; k < 3; ++k) { add(" "); add_int(s.mag[k]); }
    add(" "); add_int(s.encoder);
    add(" "); add_int(cmd.in1); add(" "); add_int(cmd.in2); add(" "); add_int(cmd.pwm);
    add(" "); add_int((armed ? 1 : 0) | (wdt_tripped_ ? 2 : 0));
    end_line();
  } else if (tel_every_ && cycle_ % tel_every_ == 0) {
    begin_line("TEL", cycle_);
    add(" "); add_int((int32_t)now_ms);
    add(" "); add_num(brain.lean_rad * 57.2957795f);
    add(" "); add_num(brain.lean_rate_rad_s * 57.2957795f);
    add(" "); add_num(brain.wheel_speed_rad_s);
    add(" "); add_num(brain.torque_nm);
    add(" "); add_int(cmd.in1); add(" "); add_int(cmd.in2); add(" "); add_int(cmd.pwm);
    add(" "); add_int(armed ? 1 : 0);
    add(" "); add(kModes[mode]);
    end_line();
  }
  return cmd;
}

}  // namespace bikelab
