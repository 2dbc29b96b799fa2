// Host shim of the few Arduino APIs the musclemon sketch uses (tests only; see host_main.cpp).
// Time is virtual: host_main.cpp advances it between calls of loop().
#pragma once

#include <stddef.h>
#include <stdint.h>

uint32_t micros();
uint32_t millis();
void delay(uint32_t ms);

class HardwareSerial {
 public:
  void begin(unsigned long baud);
  int available();
  int read();
  size_t write(const uint8_t* data, size_t n);
  explicit operator bool() const { return true; }
};

extern HardwareSerial Serial;
