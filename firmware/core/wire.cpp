#include "wire.h"

#include <math.h>
#include <string.h>

#include "pgm.h"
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

static const uint32_t kPow5[14] PROGMEM = {1UL, 5UL, 25UL, 125UL, 625UL, 3125UL, 15625UL, 78125UL,
                                   390625UL, 1953125UL, 9765625UL, 48828125UL, 244140625UL,
                                   1220703125UL};

// |v| as 6 significant digits m (100000..999999) and the decimal exponent e of the first:
// |v| ~ m·10^(e-5), rounded half to even as C's printf does. Exact, in integers, for every
// |v| below 1e6: v = M·2^-s, so |v|·10^p = M·5^p / 2^(s-p), whose bits above the half bit
// are the digits and whose lower bits say which way to round (M·5^p is one 32x32-bit
// product down to 1e-8, one more for each 13 decades below). False from 1e6 up (infinity).
static bool six_digits(float v, uint32_t* m_out, int* e_out) {
  uint32_t bits;
  memcpy(&bits, &v, 4);
  uint8_t be = (uint8_t)(bits >> 23);  // the sign bit shifted out by the cast
  if (be == 0xFF) return false;
  uint32_t mant = bits & 0x7FFFFFUL;
  int s = 149;
  if (be) { mant |= 0x800000UL; s = 150 - be; }
  else while (!(mant & 0x800000UL)) { mant <<= 1; ++s; }  // subnormal: normalised
  int e = (int)(((int32_t)(23 - s) * 1233) >> 12);    // floor(log2|v|·log10 2), at most one low
  for (uint8_t tries = 0; tries < 3; ++tries) {
    int p = 5 - e;
    int sh = s - 1 - p;  // M·5^p / 2^sh: the quotient and its half bit
    if (p < 0 || sh < 0) return false;
    // M·5^p, little-endian in 32-bit limbs, 5^13 (the most a limb holds) at a time: at
    // most 24 + 2.33·51 = 143 bits, and the read below ends by byte 19 (sh <= 121)
    union { uint32_t l[5]; uint8_t b[20]; } n;
    memset(&n, 0, sizeof n);
    n.l[0] = mant;
    uint8_t used = 1;
    for (int q = p; q > 0; q -= 13) {
      uint32_t f = pgm_read_dword(&kPow5[q > 13 ? 13 : q]), carry = 0;
      for (uint8_t i = 0; i < used; ++i) {
        uint64_t t = (uint64_t)n.l[i] * f + carry;
        n.l[i] = (uint32_t)t;
        carry = (uint32_t)(t >> 32);
      }
      if (carry) n.l[used++] = carry;
    }
    const uint8_t* b = n.b;  // little-endian on the AVR and on the host the tests run on
    uint8_t k = (uint8_t)(sh >> 3), r = (uint8_t)(sh & 7);
    uint8_t sticky = 0;  // any bit below the half bit
    for (uint8_t i = 0; i < k; ++i) sticky |= b[i];
    uint32_t w;
    memcpy(&w, b + k, 4);
    if (w & ((1UL << r) - 1)) sticky = 1;
    w >>= r;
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
  uint8_t len = 0;
  if (value == 0.0f || !(value == value)) { out[0] = '0'; out[1] = 0; return 1; }
  float v = value;
  if (v < 0) { out[len++] = '-'; v = -v; }
  // From 1e6 up, divided by ten until below: each division rounds, so the sixth digit can
  // differ from C's there (a few values in a hundred). No parameter, bound or TEL value is
  // that large; what the range check of a SET sees of one is still above every bound.
  int e = 0;
  while (v >= 1e6f && e < 40) { v /= 10.0f; ++e; }
  uint32_t m;
  int e6;
  if (!six_digits(v, &m, &e6)) {  // infinity
    memcpy(out + len, "inf", 4);
    return (uint8_t)(len + 3);
  }
  e += e6;
  char d[6];
  digits(d, m, 6);
  int8_t last = 5;
  while (last > 0 && d[last] == '0') --last;  // significant digits d[0..last]
  if (e < -4 || e >= 6) {
    out[len++] = d[0];
    if (last > 0) { out[len++] = '.'; for (int8_t i = 1; i <= last; ++i) out[len++] = d[i]; }
    out[len++] = 'e';
    out[len++] = e < 0 ? '-' : '+';
    uint8_t ae = (uint8_t)(e < 0 ? -e : e), tens = 0;  // a float's is 45 at most
    while (ae >= 10) { ae = (uint8_t)(ae - 10); ++tens; }
    out[len++] = (char)('0' + tens);
    out[len++] = (char)('0' + ae);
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

bool is_whole(const char* s) {
  if (*s == '+' || *s == '-') ++s;
  const char* p = s;
  int low = 1000;  // the place of the lowest nonzero digit (units 0, tenths -1), none yet
  while (*p >= '0' && *p <= '9') ++p;
  for (const char* q = s; q < p; ++q)
    if (*q != '0') low = (int)(p - q - 1);
  if (*p == '.') {
    int place = -1;
    for (++p; *p >= '0' && *p <= '9'; ++p, --place)
      if (*p != '0') low = place;
  }
  if (low == 1000) return true;  // zero
  int e = 0;
  bool eneg = false;
  if (*p == 'e' || *p == 'E') {
    ++p;
    if (*p == '+' || *p == '-') eneg = *p++ == '-';
    for (; *p >= '0' && *p <= '9'; ++p) if (e < 1000) e = e * 10 + (*p - '0');
  }
  return low + (eneg ? -e : e) >= 0;
}

float quantize(float v) {
  char buf[16];
  format_num(buf, v);
  float q = 0.0f;
  parse_num(buf, &q);
  return q;
}

}  // namespace bikelab
