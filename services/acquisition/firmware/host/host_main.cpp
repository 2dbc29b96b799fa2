// Runs the musclemon sketch on the host: virtual time, Serial on stdin/stdout.
//
// usage: musclemon_fw_host DURATION_US [START_US]
// stdin: lines "@<us> <text>", delivered to the sketch's Serial once the virtual clock has run <us>
// microseconds since start. stdout: exactly the bytes the sketch writes to Serial.
// The loop advances the virtual clock by 100 us per call of loop().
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
