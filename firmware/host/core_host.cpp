// Host build of the firmware's core, driven by a script on stdin. The tests in
// tests/firmware feed it the shared vectors and compare with the Python code.
//
//   L <framed line>             feed the line (plus '\n') to the robot; replies print as "> ..."
//   X <hex bytes>               feed raw bytes (hex pairs), for garbage
//   T ax ay az gx gy gz mx mz my enc now_ms
//                               one control period; prints "C in1 in2 pwm lean rate wheel torque armed"
//   K sx sy sz bx by bz gx gy gz  set the calibration
//   V name value                set a parameter directly (no protocol)
//   R                           reset (values from the emulated EEPROM)
//   F value                     print format_num(value) and quantize(value)
//
//   core_host --selftest        check the L298 write ordering, number round trips and
//                               format_num against the C library's %.6g
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "brain.h"
#include "robot.h"
#include "wire.h"

using namespace bikelab;

class HostIo : public Io {
 public:
  HostIo() { memset(eeprom, 0xFF, sizeof eeprom); }
  void write(const char* data, uint8_t n) override {
    fputs("> ", stdout);
    fwrite(data, 1, n, stdout);
  }
  void eeprom_read(uint16_t addr, void* dst, uint16_t n) override { memcpy(dst, eeprom + addr, n); }
  void eeprom_write(uint16_t addr, const void* src, uint16_t n) override { memcpy(eeprom + addr, src, n); }
  uint8_t eeprom[1024];
};

static int selftest() {
  int failures = 0;
  // Every transition between bridge states: the duty is zero whenever IN1/IN2 change.
  for (int a = 0; a < 4 * 3; ++a) {
    for (int b = 0; b < 4 * 3; ++b) {
      const uint8_t duties[3] = {0, 100, 255};
      BridgeCommand prev{(uint8_t)(a & 1), (uint8_t)((a >> 1) & 1), duties[a / 4]};
      BridgeCommand next{(uint8_t)(b & 1), (uint8_t)((b >> 1) & 1), duties[b / 4]};
      PinWrite w[4];
      uint8_t n = bridge_writes(prev, next, w);
      BridgeCommand s = prev;
      for (uint8_t k = 0; k < n; ++k) {
        if (w[k].pin == 0) s.pwm = w[k].value;
        else {
          if (s.pwm != 0) { printf("FAIL direction change with duty %d\n", s.pwm); ++failures; }
          if (w[k].pin == 1) s.in1 = w[k].value; else s.in2 = w[k].value;
        }
      }
      if (s.in1 != next.in1 || s.in2 != next.in2 || s.pwm != next.pwm) {
        printf("FAIL bridge did not reach the command\n");
        ++failures;
      }
    }
  }
  // Numbers: the echoed text parses back to exactly the value in force.
  const float samples[] = {0.0f, 1.6f, -0.05f, 0.0016f, 8e-5f, 123456.7f, 9.99999e-5f, 1e7f,
                           -3.14159265f, 0.9999f, 2.0f, 1e-12f, 65535.0f};
  for (float v : samples) {
    float q = quantize(v), r = 0.0f;
    char buf[16];
    format_num(buf, q);
    if (!parse_num(buf, &r) || r != q) { printf("FAIL round trip %s\n", buf); ++failures; }
  }
  const char* bad[] = {"", "-", ".", "1e", "nan", "inf", "1.2.3", "0x10", "1e99", " 1", "1 "};
  for (const char* t : bad) {
    float r;
    if (parse_num(t, &r)) { printf("FAIL accepted '%s'\n", t); ++failures; }
  }
  if (crc16("123456789", 9) != 0x29B1) { printf("FAIL crc16 check value\n"); ++failures; }
  const char* whole[] = {"0", "-0.000", "12", "+7.000", "1.5e1", "0.25e2", "3e0", "120e-1"};
  for (const char* t : whole)
    if (!is_whole(t)) { printf("FAIL is_whole %s\n", t); ++failures; }
  const char* part[] = {"-320448.0112102126", "15e-1", "0.25e1", "100.0000001", "1e-3"};
  for (const char* t : part)
    if (is_whole(t)) { printf("FAIL is_whole %s\n", t); ++failures; }
  // format_num is exact below 1e6: the C library's %.6g on float32 bit patterns, every
  // 7th subnormal and every 1009th normal number, both signs.
  long wrong = 0;
  for (uint32_t bits = 1; bits < 0x49742400u; bits += bits < 0x00800000u ? 7 : 1009) {
    for (uint32_t sign = 0; sign < 2; ++sign) {
      uint32_t b = bits | (sign << 31);
      float v;
      memcpy(&v, &b, 4);
      char mine[20], libc[32];
      format_num(mine, v);
      snprintf(libc, sizeof libc, "%.6g", (double)v);
      if (strcmp(mine, libc) != 0 && wrong++ < 5) printf("FAIL format %s, not %s\n", mine, libc);
    }
  }
  if (wrong) ++failures;
  printf("selftest %s\n", failures ? "FAILED" : "ok");
  return failures ? 1 : 0;
}

int main(int argc, char** argv) {
  if (argc > 1 && strcmp(argv[1], "--selftest") == 0) return selftest();
  setvbuf(stdout, NULL, _IOFBF, 1 << 16);
  HostIo io;
  Robot robot(&io);
  robot.begin();
  static char line[4096];
  uint32_t now_ms = 0;
  while (fgets(line, sizeof line, stdin)) {
    size_t n = strlen(line);
    while (n && (line[n - 1] == '\n' || line[n - 1] == '\r')) line[--n] = 0;
    if (n == 0) continue;
    char op = line[0];
    char* rest = n > 2 ? line + 2 : line + n;
    if (op == 'L') {
      for (char* p = rest; *p; ++p) robot.feed((uint8_t)*p, now_ms);
      robot.feed('\n', now_ms);
    } else if (op == 'X') {
      for (char* p = rest; p[0] && p[1]; p += 2) {
        char hex[3] = {p[0], p[1], 0};
        robot.feed((uint8_t)strtol(hex, NULL, 16), now_ms);
      }
    } else if (op == 'T') {
      RawSample s;
      long v[11];
      char* p = rest;
      for (int k = 0; k < 11; ++k) v[k] = strtol(p, &p, 10);
      for (int k = 0; k < 3; ++k) {
        s.accel[k] = (int16_t)v[k];
        s.gyro[k] = (int16_t)v[3 + k];
        s.mag[k] = (int16_t)v[6 + k];
      }
      s.encoder = (int32_t)v[9];
      now_ms = (uint32_t)v[10];
      BridgeCommand c = robot.tick(s, now_ms);
      printf("C %d %d %d %.9g %.9g %.9g %.9g %d\n", c.in1, c.in2, c.pwm, robot.brain.lean_rad,
             robot.brain.lean_rate_rad_s, robot.brain.wheel_speed_rad_s, robot.brain.torque_nm,
             robot.brain.armed ? 1 : 0);
    } else if (op == 'K') {
      char* p = rest;
      Calibration& c = robot.brain.cal;
      for (int k = 0; k < 3; ++k) c.accel_sensitivity[k] = strtof(p, &p);
      for (int k = 0; k < 3; ++k) c.accel_bias[k] = strtof(p, &p);
      for (int k = 0; k < 3; ++k) c.gyro_bias[k] = strtof(p, &p);
    } else if (op == 'V') {
      char* sp = strchr(rest, ' ');
      if (!sp) continue;
      *sp = 0;
      for (int i = 0; i < BIKELAB_N_PARAMS; ++i) {
        ParamSpec s;
        memcpy(&s, &PARAM_SPECS[i], sizeof s);
        if (strcmp(s.name, rest) == 0) robot.values[i] = strtof(sp + 1, NULL);
      }
      robot.values_changed();
      robot.brain.reset();
    } else if (op == 'R') {
      robot.begin();
    } else if (op == 'F') {
      float v = strtof(rest, NULL);
      char a[16], b[16];
      format_num(a, v);
      format_num(b, quantize(v));
      printf("F %s %s\n", a, b);
    }
  }
  return 0;
}
