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
static const char kKinds[3][7] = {"float", "int", "choice"};
static const char kEeprom[6][7] = {"ok", "blank", "magic", "schema", "crc", "range"};

// The EEPROM image (app/robot/fakebot/eeprom.py writes the same bytes): packed, so that
// the host build lays it out as the AVR does.
struct __attribute__((packed)) Stored {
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
  word_int(seq);
}

void Robot::add(const char* s) {
  uint8_t n = tx_len_;  // kept in a register: the member is written once
  char c;
  while ((c = *s++) != 0 && n < kMaxLine - 6) tx_[n++] = c;
  tx_len_ = n;
}

void Robot::add_P(const char* s) {
  char c;
  while ((c = (char)pgm_read_byte(s++)) != 0 && tx_len_ < kMaxLine - 6) tx_[tx_len_++] = c;
}

__attribute__((noinline)) void Robot::word(const char* s) { add(" "); add(s); }
__attribute__((noinline)) void Robot::word_P(const char* s) { add(" "); add_P(s); }
__attribute__((noinline)) void Robot::word_int(int32_t v) { add(" "); add_int(v); }
void Robot::word_num(float v) { add(" "); add_num(v); }
void Robot::words(const float* v, uint8_t n) { while (n--) word_num(*v++); }
void Robot::word_hex32(uint32_t v) { add(" "); add_hex32(v); }

// A parameter's value, or a bound, as its kind writes it (a choice by name).
void Robot::word_value(uint8_t i, float v) {
  ParamSpec s = spec(i);
  char buf[16];
  if (s.kind == KIND_CHOICE) choice_name(buf, i, (uint8_t)v);
  else if (s.kind == KIND_INT) format_int(buf, (int32_t)v);
  else format_num(buf, v);
  word(buf);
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

__attribute__((noinline)) void Robot::open_P(const char* verb, uint16_t seq, const char* text_P) {
  begin_line(verb, seq);
  word_P(text_P);
}

__attribute__((noinline)) void Robot::event_P(const char* text_P) { open_P("EVT", cycle_, text_P); }

void Robot::ack_P(uint16_t seq, const char* text_P) {
  open_P("ACK", seq, text_P);
  end_line();
}

void Robot::nak_word(uint16_t seq, const char* w, const char* text_P) {
  ++counters.nak;
  begin_line("NAK", seq);
  word(w);
  add_P(text_P);
  end_line();
}

void Robot::nak_P(uint16_t seq, const char* text_P) { nak_word(seq, "", text_P); }

void Robot::resend(const Answer& a) {
  memcpy(tx_, a.body, a.n);
  tx_len_ = a.n;
  end_line();
}

void Robot::add_hex32(uint32_t v) {
  static const char hex[] = "0123456789ABCDEF";
  char buf[9];
  for (int8_t k = 7; k >= 0; --k) { buf[k] = hex[v & 0xF]; v >>= 4; }
  buf[8] = 0;
  add(buf);
}

// FNV-1a (32 bit) of the values as little-endian 32-bit floats, in index order.
uint32_t Robot::hash_of(const float* v) {
  const uint8_t* b = (const uint8_t*)v;
  uint32_t h = 0x811C9DC5UL;
  for (uint16_t k = 0; k < sizeof(float) * BIKELAB_N_PARAMS; ++k) { h ^= b[k]; h *= 0x01000193UL; }
  return h;
}

void Robot::end_line() {
  static const char hex[] = "0123456789ABCDEF";
  if (recording_ && tx_len_ <= kAnswerMax) {  // the first line of an answer is remembered
    memcpy(recording_->body, tx_, tx_len_);
    recording_->n = tx_len_;
    recording_ = 0;
  }
  uint16_t crc = crc16(tx_, tx_len_);
  tx_[tx_len_++] = '*';
  for (int8_t k = 3; k >= 0; --k) tx_[tx_len_++] = hex[(crc >> (4 * k)) & 0xF];
  tx_[tx_len_++] = '\n';
  io_->write(tx_, tx_len_);
}

// --- parameters -------------------------------------------------------------------------

void Robot::defaults() {
  for (uint8_t i = 0; i < BIKELAB_N_PARAMS; ++i) values[i] = spec(i).def;
  values_changed();
}

int Robot::find_param(const char* name) const {
  if (name[0] >= '0' && name[0] <= '9') {  // an index: digits, no leading zero
    uint16_t k = 0;
    for (const char* c = name; *c; ++c) {
      if (*c < '0' || *c > '9' || k >= BIKELAB_N_PARAMS) return -1;
      k = (uint16_t)(k * 10 + (*c - '0'));
    }
    return (name[0] == '0' && name[1]) || k >= BIKELAB_N_PARAMS ? -1 : (int)k;
  }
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


void Robot::send_param(const char* verb, uint16_t seq, uint8_t i) {
  ParamSpec s = spec(i);
  begin_line(verb, seq);
  word_int(i);
  word_P(s.name);
  word(kKinds[s.kind]);
  word_value(i, values[i]);
  word_value(i, s.lo);
  word_value(i, s.hi);
  word_P(s.unit);
  end_line();
}

void Robot::nak_param(uint16_t seq, uint8_t i, const char* reason, const char* lo_override,
                      const char* hi_override, const float* from) {
  ParamSpec s = spec(i);
  ++counters.nak;
  begin_line("NAK", seq);
  word_P(s.name);
  word(reason);
  if (lo_override) word(lo_override); else word_value(i, s.lo);
  if (hi_override) word(hi_override); else word_value(i, s.hi);
  word_P(s.unit);
  word_value(i, from[i]);
  end_line();
}

// The re-arm must stay strictly inside the cutoff; NAK (blaming parameter i) if not.
// (v: the values with parameter i at x.)
bool Robot::conflict(uint16_t seq, const float* v, uint8_t i, float x) {
  float rearm = i == P_SAFETY_REARM_DEG ? x : v[P_SAFETY_REARM_DEG];
  float cutoff = i == P_SAFETY_TILT_CUTOFF_DEG ? x : v[P_SAFETY_TILT_CUTOFF_DEG];
  if (rearm < cutoff) return false;
  char bound[16];
  if (i == P_SAFETY_TILT_CUTOFF_DEG) {
    format_num(bound, rearm);
    nak_param(seq, i, "conflict", bound, 0, values);
  } else {
    format_num(bound, cutoff);
    nak_param(seq, P_SAFETY_REARM_DEG, "conflict", 0, bound, values);
  }
  return true;
}

// SET (into the values in force) and PUT (into the transaction's staged values).
void Robot::cmd_set(uint16_t seq, char** args, uint8_t nargs, float* into, bool put) {
  if (nargs != 2) { nak_P(seq, put ? PSTR("PUT args") : PSTR("SET args")); return; }
  if (put && !txn_) { nak_P(seq, PSTR("PUT order")); return; }
  int found = find_param(args[0]);
  if (found < 0) {
    nak_word(seq, args[0], PSTR(" unknown"));
    return;
  }
  uint8_t i = (uint8_t)found;
  ParamSpec s = spec(i);
  float v;
  if (s.kind == KIND_CHOICE) {
    int k = find_choice(i, args[1]);
    if (k < 0) { nak_param(seq, i, "choice", 0, 0, into); return; }
    v = (float)k;
  } else {
    if (!parse_num(args[1], &v)) { nak_param(seq, i, "value", 0, 0, into); return; }
    if (s.kind == KIND_INT) {
      if (!is_whole(args[1])) { nak_param(seq, i, "value", 0, 0, into); return; }
    } else {
      v = quantize(v);
    }
    if (!(v >= s.lo && v <= s.hi)) { nak_param(seq, i, "range", 0, 0, into); return; }
  }
  if (put) {
    staged_mask_ |= (uint32_t)1 << i;
  } else {
    if (conflict(seq, into, i, v)) return;
    dirty_ = true;
  }
  into[i] = v;
  if (!put) values_changed();
  begin_line("ACK", seq);
  word_P(s.name);
  word_value(i, v);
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

// 0 if the image is good (and, with apply, put in force), else why not (kEeprom).
uint8_t Robot::load(bool apply) {
  Stored st;
  io_->eeprom_read(kStoreAddr, &st, sizeof st);
  if (st.magic != kMagic) return st.magic == 0xFFFF ? 1 : 2;  // erased EEPROM reads 0xFF
  if (memcmp(st.schema, BIKELAB_SCHEMA_ID, 8) != 0) return 3;
  if (crc16((const char*)&st, sizeof st - sizeof st.crc) != st.crc) return 4;
  for (uint8_t i = 0; i < BIKELAB_N_PARAMS; ++i) {  // a stored value must still be legal
    ParamSpec s = spec(i);
    if (!(st.values[i] >= s.lo && st.values[i] <= s.hi)) return 5;
  }
  if (apply) {
    memcpy(values, st.values, sizeof st.values);
    memcpy(brain.cal.accel_sensitivity, st.accel_sensitivity, sizeof st.accel_sensitivity);
    memcpy(brain.cal.accel_bias, st.accel_bias, sizeof st.accel_bias);
  }
  return 0;
}

// --- life cycle -------------------------------------------------------------------------

void Robot::begin() {
  defaults();
  brain.cal.set_nominal();
  ee_ = load(true);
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
  tel_every_ = tel_phase_ = tel_stage_ = 0;
  heard_ = tel_want_ = tel_waited_ = false;
  was_armed_ = true;
  cal_kind_ = 0;
  acc_have_ = 0;
  late_sent_ = false;
  late_ = 0;
  last_tick_ms_ = window_ms_ = 0;
  window_ticks_ = loop_hz_ = 0;
  hello_ = dirty_ = txn_ = false;
  memset(answers_, 0, sizeof answers_);  // n == 0: empty
  answer_next_ = 0;
  recording_ = 0;
  values_changed();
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
  add_P(PSTR(" proto=")); add_int(kProtocol);
  add(" schema=" BIKELAB_SCHEMA_ID);
  add_P(PSTR(" boot=")); add_int(boot_id);
  add_P(PSTR(" rate=")); add_int(BIKELAB_RATE_HZ);
  add_P(PSTR(" n=")); add_int(BIKELAB_N_PARAMS);
  add_P(PSTR(" ee=")); add(kEeprom[ee_]);
  end_line();
}

void Robot::ready() {
  send_ready(0);
  if (ee_) { open_P("EVT", 0, PSTR("EEPROM")); word(kEeprom[ee_]); end_line(); }
}

void Robot::ack_hash(uint16_t seq, const char* what_P, bool changed) {
  uint32_t h = values_hash();
  begin_line("ACK", seq); word_P(what_P); word_hex32(h); end_line();
  if (changed) { event_P(PSTR("CHANGED")); word_hex32(h); end_line(); }
}

void Robot::progress() {
  begin_line("RUN", cal_seq_); add_P(PSTR(" CAL "));
  add_int(cal_n_ - cal_left_); word_int(cal_n_);
  end_line();
}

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
  heard_ = true;
  handle_line(rx_, n, now_ms);
}

static int hexval(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

static const char kVerbs[] PROGMEM = "HELLO\0STOP\0GET\0SET\0PUT\0LIST\0BEGIN\0COMMIT\0ABORT\0SAVE\0RESET\0RELOAD\0MODE\0HB\0TEL\0STAT\0C\0CAL";
enum Verb : uint8_t { V_HELLO, V_STOP, V_GET, V_SET, V_PUT, V_LIST, V_BEGIN, V_COMMIT, V_ABORT, V_SAVE, V_RESET, V_RELOAD, V_MODE, V_HB, V_TEL, V_STAT, V_C, V_CAL, V_NONE };

static uint8_t verb_of(const char* v) {
  const char* p = kVerbs;
  for (uint8_t k = 0; k < V_NONE; ++k) {
    if (strcmp_P(v, p) == 0) return k;
    while (pgm_read_byte(p++)) {}
  }
  return V_NONE;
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
  // A repeated request (same number, same CRC) gets its remembered answer, not acted on
  // again; LIST is run again, C has no answer.
  const uint8_t v = verb_of(tok[0]);
  bool remember = v != V_LIST && v != V_C && v != V_HB;
  recording_ = 0;
  if (remember) {
    for (uint8_t k = 0; k <= kRemembered; ++k) {
      Answer& a = answers_[k];
      if (a.seq == seq && a.crc == want && a.n) { ++counters.dup; resend(a); return; }
    }
    Answer* slot = &answers_[answer_next_];
    uint16_t was_seq = slot->seq, was_crc = slot->crc;  // kept if this request
    uint8_t was_n = slot->n;                            // leaves nothing to remember
    slot->seq = (uint16_t)seq;
    slot->crc = want;
    slot->n = 0;
    recording_ = slot;
    handle((uint16_t)seq, v, tok[0], tok + 2, (uint8_t)(nt - 2), now_ms);
    recording_ = 0;
    if (!slot->n) {  // nothing to remember (a calibration under way, a long answer)
      if (v != V_HELLO) { slot->seq = was_seq; slot->crc = was_crc; slot->n = was_n; }
      return;
    }
    // A COMMIT that took is also kept apart, for a repeat after any number of lines.
    if (slot->body[0] == 'A' && v == V_COMMIT)
      memcpy(&answers_[kRemembered], slot, sizeof *slot);
    answer_next_ = (uint8_t)((answer_next_ + 1) % kRemembered);
    return;
  }
  handle((uint16_t)seq, v, tok[0], tok + 2, (uint8_t)(nt - 2), now_ms);
}

static bool is(const char* a, const char* b) { return strcmp(a, b) == 0; }


void Robot::handle(uint16_t seq, uint8_t v, char* verb, char** args, uint8_t nargs,
                   uint32_t now_ms) {
  if (v == V_HELLO) {
    if (nargs < 1 || !is(args[0], "2")) { nak_P(seq, PSTR("HELLO version 2")); return; }
    hello_ = true;
    txn_ = false;
    recording_ = 0;
    for (uint8_t k = 0; k <= kRemembered; ++k) answers_[k].n = 0;
    send_ready(seq);
    return;
  }
  if (v == V_STOP) {  // always accepted
    mode = MODE_STOP;
    ack_P(seq, PSTR("STOP"));
    return;
  }
  if (!hello_) {
    nak_word(seq, verb, PSTR(" version 2"));
    return;
  }
  if (v == V_GET) {
    int i = nargs == 1 ? find_param(args[0]) : -2;
    if (i >= 0) { send_param("VAL", seq, (uint8_t)i); return; }
    if (i == -2) nak_P(seq, PSTR("GET args")); else nak_word(seq, args[0], PSTR(" unknown"));
    return;
  }
  if (v == V_SET) { cmd_set(seq, args, nargs, values, false); return; }
  if (v == V_PUT) { cmd_set(seq, args, nargs, staged_, true); return; }
  if (v == V_LIST) {
    for (uint8_t i = 0; i < BIKELAB_N_PARAMS; ++i) send_param("PAR", seq, i);
    begin_line("END", seq); add_P(PSTR(" LIST ")); add_int(BIKELAB_N_PARAMS);
    word_hex32(values_hash()); end_line();
    return;
  }
  if (v == V_BEGIN) {
    uint16_t key = recording_ ? recording_->crc : 0;  // the same BEGIN again: it stays open
    if (!(txn_ && begin_seq_ == seq && begin_crc_ == key)) {
      memcpy(staged_, values, sizeof staged_);
      staged_mask_ = 0;
      txn_ = true;
      begin_seq_ = seq;
      begin_crc_ = key;
    }
    ack_P(seq, PSTR("BEGIN"));
    return;
  }
  if (v == V_COMMIT) {
    if (!txn_) { nak_P(seq, PSTR("COMMIT order")); return; }
    float n;
    if (nargs != 1 || !parse_num(args[0], &n) || !is_whole(args[0])) { nak_P(seq, PSTR("COMMIT args")); return; }
    uint8_t have = 0;
    for (uint8_t i = 0; i < BIKELAB_N_PARAMS; ++i) have += (uint8_t)((staged_mask_ >> i) & 1);
    if (n != have) {
      ++counters.nak;
      begin_line("NAK", seq); add_P(PSTR(" COMMIT missing ")); add_int(have); end_line();
      return;
    }
    if (conflict(seq, staged_, P_SAFETY_REARM_DEG, staged_[P_SAFETY_REARM_DEG])) return;
    uint8_t changed = 0;
    for (uint8_t i = 0; i < BIKELAB_N_PARAMS; ++i) changed += staged_[i] != values[i];
    memcpy(values, staged_, sizeof values);
    values_changed();
    txn_ = false;
    if (changed) dirty_ = true;
    open_P("ACK", seq, PSTR("COMMIT")); word_int(changed);
    word_hex32(values_hash()); end_line();
    return;
  }
  if (v == V_ABORT) {
    txn_ = false;
    ack_P(seq, PSTR("ABORT"));
    return;
  }
  if (v == V_SAVE) {
    save();
    dirty_ = false;
    open_P("ACK", seq, PSTR("SAVE")); word_int(BIKELAB_N_PARAMS); end_line();
    return;
  }
  if (v == V_RESET) {
    defaults();
    dirty_ = true;
    ack_hash(seq, PSTR("RESET"), true);
    return;
  }
  if (v == V_RELOAD) {
    uint8_t why = load(true);
    if (why) {
      ++counters.nak;
      begin_line("NAK", seq); add_P(PSTR(" RELOAD eeprom ")); add(kEeprom[why]); end_line();
      return;
    }
    values_changed();
    dirty_ = false;
    ack_hash(seq, PSTR("RELOAD"), true);
    return;
  }
  if (v == V_MODE) {
    int m = -1;
    for (uint8_t k = 0; k < 3 && nargs == 1; ++k) if (is(args[0], kModes[k])) m = k;
    if (m < 0) {
      nak_P(seq, PSTR("MODE choice stop pass stop|tune|pass"));
      return;
    }
    if (m == MODE_PASS) {
      last_host_ms_ = now_ms; wdt_tripped_ = false; late_sent_ = false;
      pass_cmd_ = brain.stop_command();
    }
    if (m == MODE_TUNE && mode != MODE_TUNE) brain.reset();
    mode = (Mode)m;
    open_P("ACK", seq, PSTR("MODE")); word(kModes[m]); end_line();
    return;
  }
  if (v == V_HB) {
    last_host_ms_ = now_ms;
    late_sent_ = false;
    begin_line("ACK", seq);
    add_P(PSTR(" HB boot=")); add_int(boot_id);
    add_P(PSTR(" up=")); add_int((int32_t)now_ms);
    add_P(PSTR(" mode=")); add(kModes[mode]);
    add_P(PSTR(" hash=")); add_hex32(values_hash());
    add_P(PSTR(" dirty=")); add_int(dirty_);
    add_P(PSTR(" hz=")); add_int(loop_hz_);
    add_P(PSTR(" over=")); add_int(counters.over);
    add_P(PSTR(" late=")); add_int(late_);
    end_line();
    return;
  }
  if (v == V_TEL) {
    float rate;
    // 0 (off) or 1..100 Hz: every k-th loop, k = 2..200
    if (nargs != 1 || !parse_num(args[0], &rate) || !(rate == 0 || (rate >= 1 && rate <= kTelMaxHz))) {
      nak_P(seq, PSTR("TEL range 0 100 Hz"));
      return;
    }
    tel_every_ = rate == 0 ? 0 : (uint8_t)lroundf((float)BIKELAB_RATE_HZ / rate);
    tel_phase_ = tel_every_ ? (uint8_t)(cycle_ % tel_every_) : 0;  // due when cycle % every == 0
    tel_want_ = tel_waited_ = false;
    tel_stage_ = 0;
    open_P("ACK", seq, PSTR("TEL"));
    word_num(tel_every_ ? (float)BIKELAB_RATE_HZ / (float)tel_every_ : 0.0f);
    end_line();
    return;
  }
  if (v == V_STAT) {
    static const char names[] PROGMEM = "rx crc long bad nak wdt cut txdrop over dup";
    const uint16_t* c = (const uint16_t*)&counters;
    const char* p = names;
    begin_line("STAT", seq);
    for (uint8_t k = 0; k < sizeof counters / sizeof *c; ++k) {
      add(" ");
      char ch;
      while ((ch = (char)pgm_read_byte(p++)) != ' ' && ch) { char one[2] = {ch, 0}; add(one); }
      add("=");
      add_int(c[k]);
    }
    end_line();
    return;
  }
  if (v == V_C) {
    float f[3];
    bool ok = nargs == 3;
    for (uint8_t k = 0; ok && k < 3; ++k) ok = parse_num(args[k], &f[k]) && is_whole(args[k]);
    if (!ok) { nak_P(seq, PSTR("C args")); return; }
    if ((f[0] != 0 && f[0] != 1) || (f[1] != 0 && f[1] != 1) || f[2] < 0 || f[2] > 255) {
      nak_P(seq, PSTR("C range 0 255 PWM")); return;
    }
    if (mode != MODE_PASS) { nak_P(seq, PSTR("C mode")); return; }
    uint8_t pwm = (uint8_t)f[2], mp = brain.max_pwm();
    pass_cmd_ = BridgeCommand{(uint8_t)f[0], (uint8_t)f[1], pwm > mp ? mp : pwm};  // output clamp
    last_host_ms_ = now_ms;
    wdt_tripped_ = false;
    late_sent_ = false;
    return;
  }
  if (v == V_CAL) { cmd_cal(seq, args, nargs); return; }
  nak_word(seq, verb, PSTR(" verb"));
}

void Robot::cmd_cal(uint16_t seq, char** args, uint8_t nargs) {
  if (nargs == 1 && is(args[0], "SHOW")) {
    open_P("ACK", seq, PSTR("CAL SHOW"));
    words(brain.cal.accel_sensitivity, 9);  // sensitivity, accel bias, gyro bias
    end_line();
    return;
  }
  uint16_t key = recording_ ? recording_->crc : 0;
  if (cal_kind_ && cal_seq_ == seq && cal_crc_ == key) {  // the same request: how far it got
    recording_ = 0;
    progress();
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
    for (uint8_t k = 0; k < 3; ++k)
      if (!(acc_pos_[2 * k][k] > acc_pos_[2 * k + 1][k])) { nak_P(seq, PSTR("CAL value")); return; }
    for (uint8_t k = 0; k < 3; ++k) {
      float hi = acc_pos_[2 * k][k], lo = acc_pos_[2 * k + 1][k];
      brain.cal.accel_sensitivity[k] = (hi - lo) / 2.0f;  // the document's (max - min) / 2
      brain.cal.accel_bias[k] = (hi + lo) / 2.0f;         // and (max + min) / 2
    }
    open_P("ACK", seq, PSTR("CAL ACC"));
    words(brain.cal.accel_sensitivity, 6);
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
  cal_crc_ = key;
  cal_sum_[0] = cal_sum_[1] = cal_sum_[2] = 0;
  recording_ = 0;  // under way: RUN now, the answer (remembered) when the samples are in
  progress();
}

// --- the loop ---------------------------------------------------------------------------

BridgeCommand Robot::tick(const RawSample& s, uint32_t now_ms) {
  // Loop rate (passes in the last whole second) and overruns (periods skipped).
  const uint32_t period_ms = 1000 / BIKELAB_RATE_HZ;
  if (cycle_ && now_ms - last_tick_ms_ >= 2 * period_ms)
    counters.over = (uint16_t)(counters.over + (now_ms - last_tick_ms_) / period_ms - 1);
  last_tick_ms_ = now_ms;
  ++window_ticks_;
  if (now_ms - window_ms_ >= 1000) { loop_hz_ = window_ticks_; window_ticks_ = 0; window_ms_ = now_ms; }
  ++cycle_;
  if (cal_kind_) {
    const int16_t* src = cal_kind_ == 1 ? s.gyro : s.accel;
    for (uint8_t k = 0; k < 3; ++k) cal_sum_[k] += src[k];
    if (--cal_left_ == 0) {
      Answer& a = answers_[answer_next_];  // remembered, for a repeat of the request
      a.seq = cal_seq_;
      a.crc = cal_crc_;
      a.n = 0;
      recording_ = &a;
      answer_next_ = (uint8_t)((answer_next_ + 1) % kRemembered);
      float* mean = cal_kind_ == 1 ? brain.cal.gyro_bias : acc_pos_[cal_pos_];
      for (uint8_t k = 0; k < 3; ++k) mean[k] = (float)cal_sum_[k] / (float)cal_n_;
      begin_line("ACK", cal_seq_);
      if (cal_kind_ == 1) {
        add_P(PSTR(" CAL GYRO"));
      } else {
        add_P(PSTR(" CAL ACC")); word(kPositions[cal_pos_]);
        acc_have_ |= (uint8_t)(1 << cal_pos_);
      }
      words(mean, 3);
      end_line();
      cal_kind_ = 0;
    }
  }
  const float dt = 1.0f / BIKELAB_RATE_HZ;
  BridgeCommand own = brain.update(s, dt);
  bool armed = brain.armed;
  if (was_armed_ && !armed) {
    ++counters.cut;
    event_P(PSTR("CUTOFF")); end_line();
  } else if (armed && !was_armed_) {
    event_P(PSTR("REARM")); end_line();
  }
  was_armed_ = armed;
  // Passthrough with a quiet host: warn at half the watchdog, hold (stop_mode) at the
  // watchdog, disarm (mode stop) at twice it.
  if (mode == MODE_PASS) {
    uint32_t gap = now_ms - last_host_ms_, wd = (uint32_t)values[P_FIRMWARE_WATCHDOG_MS];
    if (!late_sent_ && 2 * gap > wd) {
      late_sent_ = true;
      ++late_;
      event_P(PSTR("LATE")); word_int((int32_t)gap); end_line();
    }
    if (!wdt_tripped_ && gap > wd) {
      wdt_tripped_ = true;
      ++counters.wdt;
      event_P(PSTR("WDT")); end_line();
    }
    if (wdt_tripped_ && gap > 2 * wd) {
      mode = MODE_STOP;
      event_P(PSTR("DISARM")); end_line();
    }
  }
  BridgeCommand cmd;
  if (!armed || mode == MODE_STOP || (mode == MODE_PASS && wdt_tripped_)) cmd = brain.stop_command();
  else if (mode == MODE_PASS) cmd = pass_cmd_;
  else cmd = own;

  // A TEL line falls due when cycle % every == 0 (tel_phase_ counts it without a
  // division). It is made over two periods, half the work in each, and a half waits a
  // period if the period has already handled a host line (a heartbeat's answer costs
  // about as much as a whole TEL line), so that no period carries both; at most one wait
  // a half. The line carries the number, time and values of the period its first half
  // ran in (the one it fell due in, unless that one waited).
  if (tel_every_ && ++tel_phase_ >= tel_every_) { tel_phase_ = 0; tel_want_ = true; }
  bool go = !heard_ || tel_waited_;
  heard_ = false;
  if (mode == MODE_PASS) {
    tel_want_ = false;
    tel_stage_ = 0;
    begin_line("RAW", cycle_);
    for (uint8_t k = 0; k < 3; ++k) { word_int(s.accel[k]); }
    for (uint8_t k = 0; k < 3; ++k) { word_int(s.gyro[k]); }
    for (uint8_t k = 0; k < 3; ++k) { word_int(s.mag[k]); }
    word_int(s.encoder);
    word_int(cmd.in1); word_int(cmd.in2); word_int(cmd.pwm);
    word_int((armed ? 1 : 0) | (wdt_tripped_ ? 2 : 0));
    end_line();
  } else if (tel_stage_ || tel_want_) {
    tel_waited_ = !go;
    if (go && tel_stage_) {
      begin_line("TEL", tel_cycle_);
      word_int((int32_t)tel_ms_);
      add(tel_text_);
      word_num(tel_wheel_);
      word_num(tel_torque_);
      word_int(tel_cmd_.in1); word_int(tel_cmd_.in2); word_int(tel_cmd_.pwm);
      word_int(tel_armed_ ? 1 : 0);
      word(kModes[tel_mode_]);
      end_line();
      tel_stage_ = 0;
    } else if (go) {
      tel_want_ = false;
      tel_stage_ = 1;
      tel_cycle_ = cycle_;
      tel_ms_ = now_ms;
      tel_wheel_ = brain.wheel_speed_rad_s;
      tel_torque_ = brain.torque_nm;
      tel_cmd_ = cmd;
      tel_armed_ = armed;
      tel_mode_ = mode;
      char* p = tel_text_;
      *p++ = ' ';
      p += format_num(p, brain.lean_rad * 57.2957795f);
      *p++ = ' ';
      format_num(p, brain.lean_rate_rad_s * 57.2957795f);
    }
  }
  return cmd;
}

}  // namespace bikelab
