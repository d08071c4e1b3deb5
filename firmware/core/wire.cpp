#include "wire.h"

#include <math.h>
#include <string.h>
#ifdef __AVR__
#include <util/crc16.h>
#endif

namespace bikelab {

// A byte at a time, without a table (the polynomial's structure: x ^= x >> 4, then three
// shifted copies); on the AVR, avr-libc's hand-written assembly of the same steps
// (_crc_xmodem_update: this polynomial, unreflected; the 0xFFFF start is the caller's),
// about 20 cycles a byte.
uint16_t crc16_update(uint16_t crc, uint8_t byte) {
#ifdef __AVR__
  return _crc_xmodem_update(crc, byte);
#else
  uint8_t x = (uint8_t)((crc >> 8) ^ byte);
  x ^= (uint8_t)(x >> 4);
  return (uint16_t)((crc << 8) ^ ((uint16_t)x << 12) ^ ((uint16_t)x << 5) ^ x);
#endif
}

uint16_t crc16(const char* data, size_t n) {
  uint16_t crc = 0xFFFF;
  for (size_t i = 0; i < n; ++i) crc = crc16_update(crc, (uint8_t)data[i]);
  return crc;
}

// Decimal digits by subtracting powers of ten: the AVR has no divide instruction, and a
// 32-bit division in software costs ~600 cycles a digit (the cycle budget, docs/firmware.md).
static const uint32_t kPow10[10] = {1000000000UL, 100000000UL, 10000000UL, 1000000UL,
                                    100000UL, 10000UL, 1000UL, 100UL, 10UL, 1UL};

// The `n` lowest decimal digits of u (u < 10^n), most significant first.
static void digits(char* out, uint32_t u, uint8_t n) {
  for (uint8_t k = (uint8_t)(10 - n); k < 10; ++k) {
    uint32_t p = kPow10[k];
    char d = '0';
    while (u >= p) { u -= p; ++d; }
    *out++ = d;
  }
}

uint8_t format_int(char* out, int32_t v) {
  uint8_t len = 0;
  uint32_t u = v < 0 ? (uint32_t)(-(v + 1)) + 1u : (uint32_t)v;
  if (v < 0) out[len++] = '-';
  uint8_t n = 1;
  while (n < 10 && u >= kPow10[9 - n]) ++n;
  digits(out + len, u, n);
  len = (uint8_t)(len + n);
  out[len] = 0;
  return len;
}

static double pow10i(int e) {
  double r = 1.0, b = 10.0;
  bool neg = e < 0;
  unsigned k = (unsigned)(neg ? -e : e);
  while (k) { if (k & 1) r *= b; b *= b; k >>= 1; }
  return neg ? 1.0 / r : r;
}

// |v| as 6 significant digits m (100000..999999) and the decimal exponent e of the first:
// |v| ~ m·10^(e-5), rounded half to even as C's printf does. Exact, in integers, from 1e-4
// to 1e6 (where %.6g writes no exponent): v = M·2^-s, so |v|·10^p = M·10^p / 2^s, a
// product of at most 54 bits. False outside that range.
static bool six_digits(float v, uint32_t* m_out, int* e_out) {
  uint32_t bits;
  memcpy(&bits, &v, 4);
  uint8_t be = (uint8_t)(bits >> 23);  // the sign bit shifted out by the cast
  uint32_t mant = (bits & 0x7FFFFFUL) | 0x800000UL;
  int s = 150 - be;                                   // |v| = mant / 2^s
  int e = (int)(((int32_t)(23 - s) * 1233) >> 12);    // floor(log2|v|·log10 2), at most one low
  for (uint8_t tries = 0; tries < 3; ++tries) {
    int p = 5 - e;
    if (p < 0 || p > 9) return false;
    union { uint64_t w; uint8_t b[12]; } n;
    n.w = (uint64_t)mant * kPow10[9 - p];
    n.b[8] = n.b[9] = n.b[10] = n.b[11] = 0;
    // n / 2^(s-1) (the quotient and its half bit) by bytes, then bits: s is 4..53 here
    uint8_t s1 = (uint8_t)(s - 1), k = (uint8_t)(s1 >> 3), sh = (uint8_t)(s1 & 7);
    uint8_t sticky = 0;  // any bit below the half bit
    for (uint8_t i = 0; i < k; ++i) sticky |= n.b[i];
    uint32_t w;
    memcpy(&w, n.b + k, 4);
    if (w & ((1UL << sh) - 1)) sticky = 1;
    w >>= sh;
    uint32_t m = w >> 1;
    if (m >= 1000000UL) { ++e; continue; }             // e was one too small
    if ((w & 1) && (sticky || (m & 1))) ++m;           // round half to even
    if (m < 100000UL) { --e; continue; }                // one too large
    if (m == 1000000UL) { m = 100000UL; ++e; }          // 999999.5 and up: the next decade
    *m_out = m;
    *e_out = e;
    return true;
  }
  return false;
}

uint8_t format_num(char* out, float value) {
  double v = value;
  uint8_t len = 0;
  if (v == 0.0 || !(v == v)) { out[0] = '0'; out[1] = 0; return 1; }
  if (v < 0) { out[len++] = '-'; v = -v; }
  int e = 0;
  uint32_t m;
  if (!six_digits(value, &m, &e)) {
    // Outside six_digits' range, in floating point: floor(log10(v)) by scaling a copy
    // (log10 costs ~3,000 cycles on the AVR); near a power of ten it may be one off, which
    // the two corrections below absorb.
    e = 0;
    for (float t = (float)v; t >= 10.0f && e < 40; t *= 0.1f) ++e;
    for (float t = (float)v; t < 1.0f && e > -46; t *= 10.0f) --e;
    double scaled = v * pow10i(5 - e);
    m = (uint32_t)(scaled + 0.5);
    if (m >= 1000000UL) { m = (m + 5) / 10; ++e; }
    if (m < 100000UL) { m = (uint32_t)(v * pow10i(6 - e) + 0.5); --e; }
  }
  char d[6];
  digits(d, m, 6);
  int8_t last = 5;
  while (last > 0 && d[last] == '0') --last;  // significant digits d[0..last]
  if (e < -4 || e >= 6) {
    out[len++] = d[0];
    if (last > 0) { out[len++] = '.'; for (int8_t i = 1; i <= last; ++i) out[len++] = d[i]; }
    out[len++] = 'e';
    out[len++] = e < 0 ? '-' : '+';
    int ae = e < 0 ? -e : e;
    if (ae >= 100) out[len++] = (char)('0' + ae / 100);
    out[len++] = (char)('0' + (ae / 10) % 10);
    out[len++] = (char)('0' + ae % 10);
  } else if (e >= 0) {
    for (int8_t i = 0; i <= e; ++i) out[len++] = i <= last ? d[i] : '0';
    if (last > e) { out[len++] = '.'; for (int8_t i = (int8_t)(e + 1); i <= last; ++i) out[len++] = d[i]; }
  } else {
    out[len++] = '0';
    out[len++] = '.';
    for (int i = -1; i > e; --i) out[len++] = '0';
    for (int8_t i = 0; i <= last; ++i) out[len++] = d[i];
  }
  out[len] = 0;
  return len;
}

bool parse_num(const char* s, float* out) {
  uint8_t n = 0;
  bool neg = false, any = false;
  if (s[n] == '+' || s[n] == '-') neg = s[n++] == '-';
  uint32_t mant = 0;
  int exp10 = 0;
  uint8_t digits = 0;
  while (s[n] >= '0' && s[n] <= '9') {
    any = true;
    if (digits < 9) { mant = mant * 10 + (uint32_t)(s[n] - '0'); if (mant) ++digits; } else ++exp10;
    ++n;
  }
  if (s[n] == '.') {
    ++n;
    while (s[n] >= '0' && s[n] <= '9') {
      any = true;
      if (digits < 9) { mant = mant * 10 + (uint32_t)(s[n] - '0'); if (mant) ++digits; --exp10; }
      ++n;
    }
  }
  if (!any) return false;
  if (s[n] == 'e' || s[n] == 'E') {
    ++n;
    bool eneg = false;
    if (s[n] == '+' || s[n] == '-') eneg = s[n++] == '-';
    if (!(s[n] >= '0' && s[n] <= '9')) return false;
    int e = 0;
    while (s[n] >= '0' && s[n] <= '9') { if (e < 1000) e = e * 10 + (s[n] - '0'); ++n; }
    exp10 += eneg ? -e : e;
  }
  if (s[n] != 0 || n > 24) return false;
  if (mant == 0) { *out = 0.0f; return true; }
  if (exp10 > 38 + 9 || exp10 < -45 - 9) return false;
  // 10^-k is not exact in binary but 10^k is (to 10^10): dividing by it rounds once, so a
  // number of up to 7 digits (quantize's) lands on the nearest float.
  double v = exp10 < 0 && exp10 >= -10 ? (double)mant / pow10i(-exp10)
                                        : (double)mant * pow10i(exp10);
  if (v > 3.4e38) return false;
  *out = (float)(neg ? -v : v);
  return true;
}

float quantize(float v) {
  char buf[16];
  format_num(buf, v);
  float q = 0.0f;
  parse_num(buf, &q);
  return q;
}

}  // namespace bikelab
