// Program-memory access that compiles both for the AVR and on the host.
#pragma once
#ifdef __AVR__
#include <avr/pgmspace.h>
#else
#include <string.h>
#define PROGMEM
#define PSTR(s) (s)
#define memcpy_P memcpy
#define strlen_P strlen
#define strcmp_P strcmp
#define pgm_read_byte(p) (*(const uint8_t*)(p))
#define pgm_read_dword(p) (*(const uint32_t*)(p))
#endif
