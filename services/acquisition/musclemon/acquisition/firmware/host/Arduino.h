// Host shim of the few Arduino APIs the musclemon sketch uses (tests only; see host_main.cpp).
// Time is virtual: host_main.cpp advances it between calls of loop(). Pins 2 and 3 are wired to a
// modelled HX711 (always ready, deterministic counts) so the sketch's own driver runs unchanged.
#pragma once

#include <stddef.h>
#include <stdint.h>

#define INPUT 0
#define OUTPUT 1
#define LOW 0
#define HIGH 1

uint32_t micros();
uint32_t millis();
void delay(uint32_t ms);
void delayMicroseconds(unsigned int us);
void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t value);
int digitalRead(uint8_t pin);
inline void noInterrupts() {}
inline void interrupts() {}

extern uint8_t TCCR1B, TCCR2B;  // the timers the sketch stops

class HardwareSerial {
 public:
  void begin(unsigned long baud);
  int available();
  int read();
  size_t write(const uint8_t* data, size_t n);
  explicit operator bool() const { return true; }
};

extern HardwareSerial Serial;
