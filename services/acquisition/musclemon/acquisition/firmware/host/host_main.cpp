// Runs the musclemon sketch on the host: virtual time, Serial on stdin/stdout.
//
// usage: musclemon_fw_host DURATION_US [START_US]
// stdin: lines "@<us> <text>", delivered to the sketch's Serial once the virtual clock has run <us>
// microseconds since start. stdout: exactly the bytes the sketch writes to Serial.
// The loop advances the virtual clock by 100 us per call of loop(). The HX711 on pins 2 (DOUT) and 3
// (SCK) is always ready (SCK held high over 60 us restarts its word) and shifts out, MSB first, an 83000-count offset plus a 4 s curl of up to
// 15 N at 2280 counts/N (clamped to 24 bits), sampled when its first bit is clocked.
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include <string>
#include <vector>

#include "Arduino.h"

static uint64_t g_start_us = 0;
static uint64_t g_now_us = 0;

uint32_t micros() { return (uint32_t)g_now_us; }
uint32_t millis() { return (uint32_t)(g_now_us / 1000u); }
void delay(uint32_t ms) { g_now_us += (uint64_t)ms * 1000u; }
static int g_sck = LOW;
static unsigned g_sck_high_us = 0;
// The virtual clock moves only between loops; a delay only counts how long SCK stays high.
void delayMicroseconds(unsigned int us) {
  if (g_sck == HIGH) g_sck_high_us += us;
}
uint8_t TCCR1B = 0, TCCR2B = 0;

static int g_pulses = 0;
static uint32_t g_word = 0;
static int g_dout = LOW;

static uint32_t hx711_value() {
  double t = micros() * 1e-6;
  double f = 15.0 * 0.5 * (1.0 - cos(2.0 * 3.141592653589793 * t / 4.0));
  long v = 83000L + (long)(f * 2280.0);
  if (v > 8388607L) v = 8388607L;
  return (uint32_t)v & 0xFFFFFFu;
}

void pinMode(uint8_t, uint8_t) {}

void digitalWrite(uint8_t pin, uint8_t value) {
  if (pin != 3 || value == g_sck) return;
  g_sck = value;
  if (value != HIGH) {
    if (g_sck_high_us > 60) g_pulses = 0, g_dout = LOW;  // powered down and up: a fresh word
    return;
  }
  g_sck_high_us = 0;
  if (g_pulses == 0) g_word = hx711_value();
  g_pulses++;
  if (g_pulses <= 24) {
    g_dout = (int)((g_word >> (24 - g_pulses)) & 1u);
  } else {
    g_dout = LOW;  // always ready again at once
    g_pulses = 0;
  }
}

int digitalRead(uint8_t pin) { return pin == 2 ? g_dout : LOW; }

struct Scheduled {
  uint64_t at_us;
  std::string text;
};
static std::vector<Scheduled> g_inbox;
static size_t g_next = 0;
static std::string g_rx;
static size_t g_rx_pos = 0;

HardwareSerial Serial;

void HardwareSerial::begin(unsigned long) {}

int HardwareSerial::available() {
  while (g_next < g_inbox.size() && g_now_us - g_start_us >= g_inbox[g_next].at_us) {
    g_rx += g_inbox[g_next].text;
    g_rx += '\n';
    g_next++;
  }
  return (int)(g_rx.size() - g_rx_pos);
}

int HardwareSerial::read() {
  if (available() <= 0) return -1;
  return (unsigned char)g_rx[g_rx_pos++];
}

size_t HardwareSerial::write(const uint8_t* data, size_t n) { return fwrite(data, 1, n, stdout); }

#include "../musclemon_hx711/musclemon_hx711.ino"

int main(int argc, char** argv) {
  if (argc < 2) {
    fprintf(stderr, "usage: %s DURATION_US [START_US]\n", argv[0]);
    return 2;
  }
  uint64_t duration = strtoull(argv[1], nullptr, 10);
  g_start_us = g_now_us = argc > 2 ? strtoull(argv[2], nullptr, 10) : 0;
  char buf[512];
  while (fgets(buf, sizeof buf, stdin)) {
    std::string line(buf);
    while (!line.empty() && (line.back() == '\n' || line.back() == '\r')) line.pop_back();
    if (line.empty() || line[0] != '@') continue;
    size_t sp = line.find(' ');
    if (sp == std::string::npos) continue;
    g_inbox.push_back({strtoull(line.c_str() + 1, nullptr, 10), line.substr(sp + 1)});
  }
  setup();
  while (g_now_us - g_start_us < duration) {
    loop();
    g_now_us += 100;
  }
  fflush(stdout);
  return 0;
}
