// The wire format's primitives: CRC-16/CCITT-FALSE, numbers as %.6g writes them, and
// strict number parsing (no NaN, no infinity). Plain C++: builds on the AVR and the host.
#pragma once
#include <stdint.h>
#include <stddef.h>

namespace bikelab {

// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF; crc16("123456789") == 0x29B1.
uint16_t crc16_update(uint16_t crc, uint8_t byte);
uint16_t crc16(const char* data, size_t n);

// Writes v like C's "%.6g" (6 significant digits) into out (at least 16 bytes): exactly so
// (in integers, rounded half to even) below 1e6, the sixth digit possibly off by one above;
// 0 for NaN and for either zero, inf for infinity. Returns the length.
uint8_t format_num(char* out, float v);
uint8_t format_int(char* out, int32_t v);

// A finite decimal number ([+-]digits[.digits][e[+-]digits]) or false.
bool parse_num(const char* text, float* out);

// Whether a number parse_num accepted is written as a whole number (no nonzero digit below
// the units once the exponent is applied): "-320448.0112" is not, though its float is.
bool is_whole(const char* text);

// What a 32-bit float robot holds after being sent v: v rounded to 6 significant digits,
// so that the echoed text parses back to exactly the value in force.
float quantize(float v);

}  // namespace bikelab
