// musclemon bedside firmware: an HX711 load-cell amplifier streamed over USB serial.
//
// Speaks docs/serial-protocol.md (version 1) through musclemon_protocol.h. Wiring: HX711 DOUT to
// pin 2, SCK to pin 3, gain 128 (channel A), read by the driver in mm_hx711.h (no library to
// install). Pin 8 is high while loop() runs (a marker for a logic analyser and for the emulator's
// timing, docs/serial-protocol.md). At boot it prints "# boot", a hello line, and streams at
// MM_DEFAULT_RATE_HZ; the host may send C,START / C,STOP / C,RATE,<Hz> / C,TARE / C,HELLO at any
// time. A sample due while DOUT stays high for MM_ADC_TIMEOUT_US gives E,ADC_TIMEOUT and a power
// cycle of the HX711; streaming goes on when it converts again (no sequence number is used meanwhile).
//
// An HX711 converts at 10 or 80 Hz (its RATE pin); faster rates need a faster ADC behind the same
// protocol. At 115200 baud a sample line of up to 38 bytes leaves room for about 300 samples/s, so
// RATE refuses anything the baud rate cannot carry (use 500000 baud or a native-USB board for 1 kHz).

#include <Arduino.h>

#include "mm_hx711.h"
#include "musclemon_protocol.h"

#ifndef MM_BAUD
#define MM_BAUD 115200UL
#endif
#ifndef MM_DEVICE_ID
#define MM_DEVICE_ID "ARD-HX711-01"
#endif
#define MM_FIRMWARE "1.0.0"
#define MM_DEFAULT_RATE_HZ 80
#define MM_TARE_SAMPLES 16
#define MM_DOUT_PIN 2
#define MM_SCK_PIN 3
#define MM_LOOP_PIN 8
// Longer than the HX711's slowest settling (4 periods at 10 Hz, 400 ms after a reset).
#define MM_ADC_TIMEOUT_US 500000UL

static mm_hx711 g_adc;
static uint32_t g_seq = 0;          // sample sequence number, from 0 at boot (wraps at 2^32)
static uint16_t g_rate_hz = MM_DEFAULT_RATE_HZ;
static uint32_t g_period_us = 1000000UL / MM_DEFAULT_RATE_HZ;
static uint32_t g_next_us = 0;      // when the next sample is due (micros(), wraps)
static bool g_streaming = true;
static char g_out[MM_MAX_LINE];
static char g_cmd[MM_MAX_LINE];
static uint8_t g_cmd_len = 0;
static bool g_cmd_overflow = false;
static int32_t g_tare_n = -1;       // -1: no tare running
static int64_t g_tare_sum = 0;

static void send(size_t n) { Serial.write((const uint8_t*)g_out, n); }

static void send_hello() { send(mm_format_hello(g_out, MM_FIRMWARE, "HX711", g_rate_hz, MM_DEVICE_ID)); }

static bool baud_allows(uint16_t rate_hz) {
  // 10 bits per byte on the wire (start + 8 data + stop).
  return (uint32_t)rate_hz * MM_MAX_SAMPLE_LINE * 10UL <= MM_BAUD;
}

static void handle_command(const char* line, size_t n) {
  uint16_t rate = 0;
  char detail[12];
  switch (mm_parse_command(line, n, &rate)) {
    case MM_CMD_START:
      if (!g_streaming) g_next_us = micros();
      g_streaming = true;
      send(mm_format_ack(g_out, "START", true, ""));
      break;
    case MM_CMD_STOP:
      g_streaming = false;
      send(mm_format_ack(g_out, "STOP", true, ""));
      break;
    case MM_CMD_RATE:
      if (!baud_allows(rate)) {
        send(mm_format_ack(g_out, "RATE", false, "baud"));
        break;
      }
      g_rate_hz = rate;
      g_period_us = 1000000UL / rate;
      g_next_us = micros();
      detail[mm_put_u32(detail, rate)] = '\0';
      send(mm_format_ack(g_out, "RATE", true, detail));
      break;
    case MM_CMD_TARE:
      g_tare_n = 0;
      g_tare_sum = 0;
      break;
    case MM_CMD_HELLO:
      send_hello();
      break;
    case MM_CMD_BAD_CHECKSUM:
      send(mm_format_error(g_out, "BAD_COMMAND", "checksum"));
      break;
    case MM_CMD_BAD_ARGUMENT:
      send(mm_format_error(g_out, "BAD_COMMAND", "argument"));
      break;
    default:
      send(mm_format_error(g_out, "BAD_COMMAND", "unknown"));
      break;
  }
}

static void read_commands() {
  while (Serial.available() > 0) {
    int c = Serial.read();
    if (c < 0) return;
    if (c == '\n') {
      if (!g_cmd_overflow) handle_command(g_cmd, g_cmd_len);
      g_cmd_len = 0;
      g_cmd_overflow = false;
    } else if (g_cmd_len < sizeof(g_cmd) - 1) {
      g_cmd[g_cmd_len++] = (char)c;
    } else {
      g_cmd_overflow = true;  // an over-long line is dropped whole
    }
  }
}

static void finish_tare(int32_t counts) {
  if (g_tare_n < 0) return;
  g_tare_sum += counts;
  if (++g_tare_n < MM_TARE_SAMPLES) return;
  char detail[16];
  int32_t mean = (int32_t)(g_tare_sum / MM_TARE_SAMPLES);
  detail[mm_put_i32(detail, mean)] = '\0';
  send(mm_format_ack(g_out, "TARE", true, detail));
  g_tare_n = -1;
}

void setup() {
  // The core starts timers 1 and 2 for analogWrite(); nothing here uses PWM, so stop their clocks
  // (no effect on the stream; under simavr their compare events are the dearest part of the loop).
  TCCR1B = 0;
  TCCR2B = 0;
  Serial.begin(MM_BAUD);
  pinMode(MM_LOOP_PIN, OUTPUT);
  mm_hx711_begin(&g_adc, MM_DOUT_PIN, MM_SCK_PIN);
  // A reset can cut the line being sent; this comment ends it, so the hello after it arrives whole
  // (the host counts one bad line instead of losing the hello).
  Serial.write((const uint8_t*)"# boot\n", 7);
  send_hello();
  g_next_us = micros();
}

static void sample_if_due() {
  if (!g_streaming) return;
  uint32_t now = micros();
  if ((int32_t)(now - g_next_us) < 0) return;
  if (!mm_hx711_ready(&g_adc)) {
    if (now - g_next_us < MM_ADC_TIMEOUT_US) return;
    // No data-ready for the whole timeout: say so, reset the chip, and wait again from now.
    send(mm_format_error(g_out, "ADC_TIMEOUT", "no data-ready in 500 ms"));
    mm_hx711_power_cycle(&g_adc);
    g_next_us = micros();
    return;
  }
  // Schedule from the due time, not from now, so the rate does not drift; if the loop fell more than
  // a period behind (a long command, a late ADC), resynchronise instead of bursting.
  g_next_us += g_period_us;
  if ((int32_t)(now - g_next_us) > (int32_t)g_period_us) g_next_us = now + g_period_us;
  int32_t counts = mm_hx711_read(&g_adc);
  send(mm_format_sample(g_out, g_seq++, now, counts));
  finish_tare(counts);
}

void loop() {
  digitalWrite(MM_LOOP_PIN, HIGH);
  read_commands();
  sample_if_due();
  digitalWrite(MM_LOOP_PIN, LOW);
}
