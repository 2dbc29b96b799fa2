// musclemon serial protocol, version 1: the device side of docs/serial-protocol.md.
//
// Framing only, no Arduino dependency (plain C++ that avr-g++ and the host g++ both compile), so
// tests/acquisition/test_firmware.py can build it on the host and parse its output with the Python parser
// (musclemon.serial_protocol): the two cannot drift apart.
//
// A frame is ASCII "<type>,<fields>*<CRC>\n"; CRC is CRC-16/XMODEM (poly 0x1021, init 0) of the
// bytes before '*', four upper-case hex digits.
#pragma once

#include <stddef.h>
#include <stdint.h>

#define MM_PROTOCOL_VERSION 1
#define MM_MAX_LINE 96         // longest line, terminator included
#define MM_MAX_SAMPLE_LINE 38  // "S,4294967295,4294967295,-8388608*1630\n"
#define MM_MIN_RATE_HZ 1
#define MM_MAX_RATE_HZ 1000

static inline uint16_t mm_crc16_update(uint16_t crc, uint8_t b) {
  crc ^= (uint16_t)((uint16_t)b << 8);
  for (uint8_t i = 0; i < 8; i++) {
    crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
  }
  return crc;
}

static inline uint16_t mm_crc16(const char* s, size_t n) {
  uint16_t crc = 0;
  for (size_t i = 0; i < n; i++) crc = mm_crc16_update(crc, (uint8_t)s[i]);
  return crc;
}

// Decimal digits of v at out; returns the number of characters written (no terminator).
static inline size_t mm_put_u32(char* out, uint32_t v) {
  char tmp[10];
  size_t n = 0;
  do {
    tmp[n++] = (char)('0' + (v % 10u));
    v /= 10u;
  } while (v != 0u);
  for (size_t i = 0; i < n; i++) out[i] = tmp[n - 1 - i];
  return n;
}

static inline size_t mm_put_i32(char* out, int32_t v) {
  if (v < 0) {
    out[0] = '-';
    return 1 + mm_put_u32(out + 1, (uint32_t)(-(int64_t)v));
  }
  return mm_put_u32(out, (uint32_t)v);
}

static inline size_t mm_put_str(char* out, const char* s, size_t room) {
  size_t n = 0;
  // '*', ',' and newlines would break the frame: replace them.
  while (s[n] != '\0' && n < room) {
    char c = s[n];
    out[n] = (c == '*' || c == ',' || c == '\n' || c == '\r') ? '_' : c;
    n++;
  }
  return n;
}

// Append "*CRC\n" to the body buf[0..n) and return the full length.
static inline size_t mm_finish(char* buf, size_t n) {
  static const char hex[] = "0123456789ABCDEF";
  uint16_t crc = mm_crc16(buf, n);
  buf[n++] = '*';
  buf[n++] = hex[(crc >> 12) & 0xF];
  buf[n++] = hex[(crc >> 8) & 0xF];
  buf[n++] = hex[(crc >> 4) & 0xF];
  buf[n++] = hex[crc & 0xF];
  buf[n++] = '\n';
  return n;
}

// "S,<seq>,<t_us>,<counts>": buf must hold MM_MAX_SAMPLE_LINE bytes.
static inline size_t mm_format_sample(char* buf, uint32_t seq, uint32_t t_us, int32_t counts) {
  size_t n = 0;
  buf[n++] = 'S';
  buf[n++] = ',';
  n += mm_put_u32(buf + n, seq);
  buf[n++] = ',';
  n += mm_put_u32(buf + n, t_us);
  buf[n++] = ',';
  n += mm_put_i32(buf + n, counts);
  return mm_finish(buf, n);
}

// "H,<protocol>,<firmware>,<adc>,<rate_hz>,<device_id>": buf must hold MM_MAX_LINE bytes.
static inline size_t mm_format_hello(char* buf, const char* firmware, const char* adc, uint16_t rate_hz,
                                     const char* device_id) {
  size_t n = 0;
  buf[n++] = 'H';
  buf[n++] = ',';
  n += mm_put_u32(buf + n, MM_PROTOCOL_VERSION);
  buf[n++] = ',';
  n += mm_put_str(buf + n, firmware, 16);
  buf[n++] = ',';
  n += mm_put_str(buf + n, adc, 8);
  buf[n++] = ',';
  n += mm_put_u32(buf + n, rate_hz);
  buf[n++] = ',';
  n += mm_put_str(buf + n, device_id, 32);
  return mm_finish(buf, n);
}

// "A,<verb>,ok|err,<detail>"
static inline size_t mm_format_ack(char* buf, const char* verb, bool ok, const char* detail) {
  size_t n = 0;
  buf[n++] = 'A';
  buf[n++] = ',';
  n += mm_put_str(buf + n, verb, 8);
  buf[n++] = ',';
  if (ok) {
    buf[n++] = 'o';
    buf[n++] = 'k';
  } else {
    buf[n++] = 'e';
    buf[n++] = 'r';
    buf[n++] = 'r';
  }
  buf[n++] = ',';
  n += mm_put_str(buf + n, detail, 40);
  return mm_finish(buf, n);
}

// "E,<code>,<text>"
static inline size_t mm_format_error(char* buf, const char* code, const char* text) {
  size_t n = 0;
  buf[n++] = 'E';
  buf[n++] = ',';
  n += mm_put_str(buf + n, code, 16);
  buf[n++] = ',';
  n += mm_put_str(buf + n, text, 50);
  return mm_finish(buf, n);
}

enum mm_command {
  MM_CMD_START,
  MM_CMD_STOP,
  MM_CMD_RATE,
  MM_CMD_TARE,
  MM_CMD_HELLO,
  MM_CMD_BAD_CHECKSUM,
  MM_CMD_BAD_ARGUMENT,
  MM_CMD_UNKNOWN,
};

static inline int mm_hexval(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

static inline bool mm_equal(const char* a, size_t n, const char* lit) {
  size_t i = 0;
  for (; i < n; i++) {
    if (lit[i] == '\0' || lit[i] != a[i]) return false;
  }
  return lit[i] == '\0';
}

// Parse one command line (without its '\n'; a trailing '\r' is ignored). "*CRC" may be omitted
// (a person typing in a serial monitor); when present it must match. RATE takes a whole number of
// Hz from MM_MIN_RATE_HZ to MM_MAX_RATE_HZ, stored in *rate_hz.
static inline mm_command mm_parse_command(const char* line, size_t n, uint16_t* rate_hz) {
  if (n > 0 && line[n - 1] == '\r') n--;
  size_t body = n;
  for (size_t i = 0; i < n; i++) {
    if (line[i] == '*') {
      body = i;
      break;
    }
  }
  if (body < n) {
    if (n - body != 5) return MM_CMD_BAD_CHECKSUM;
    uint16_t want = 0;
    for (size_t i = body + 1; i < n; i++) {
      int h = mm_hexval(line[i]);
      if (h < 0) return MM_CMD_BAD_CHECKSUM;
      want = (uint16_t)((want << 4) | (uint16_t)h);
    }
    if (want != mm_crc16(line, body)) return MM_CMD_BAD_CHECKSUM;
  }
  if (body < 3 || line[0] != 'C' || line[1] != ',') return MM_CMD_UNKNOWN;
  const char* verb = line + 2;
  size_t vlen = 0;
  while (2 + vlen < body && verb[vlen] != ',') vlen++;
  const char* arg = (2 + vlen < body) ? verb + vlen + 1 : 0;
  size_t alen = arg ? body - (size_t)(arg - line) : 0;
  if (mm_equal(verb, vlen, "RATE")) {
    if (!arg || alen == 0 || alen > 4) return MM_CMD_BAD_ARGUMENT;
    uint32_t v = 0;
    for (size_t i = 0; i < alen; i++) {
      if (arg[i] < '0' || arg[i] > '9') return MM_CMD_BAD_ARGUMENT;
      v = v * 10u + (uint32_t)(arg[i] - '0');
    }
    if (v < MM_MIN_RATE_HZ || v > MM_MAX_RATE_HZ) return MM_CMD_BAD_ARGUMENT;
    *rate_hz = (uint16_t)v;
    return MM_CMD_RATE;
  }
  if (arg) return MM_CMD_BAD_ARGUMENT;
  if (mm_equal(verb, vlen, "START")) return MM_CMD_START;
  if (mm_equal(verb, vlen, "STOP")) return MM_CMD_STOP;
  if (mm_equal(verb, vlen, "TARE")) return MM_CMD_TARE;
  if (mm_equal(verb, vlen, "HELLO")) return MM_CMD_HELLO;
  return MM_CMD_UNKNOWN;
}
