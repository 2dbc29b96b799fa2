// Host shim of the bogde/HX711 API used by the sketch: always ready, deterministic counts.
#pragma once

#include <math.h>
#include <stdint.h>

#include "Arduino.h"

class HX711 {
 public:
  void begin(uint8_t dout, uint8_t sck, uint8_t gain = 128) {
    (void)dout;
    (void)sck;
    gain_ = gain;
  }
  bool is_ready() { return true; }
  long read() {
    // 83000 counts slack offset plus a 4 s curl of up to 15 N at 2280 counts/N, and a 24-bit clamp.
    double t = micros() * 1e-6;
    double f = 15.0 * 0.5 * (1.0 - cos(2.0 * 3.141592653589793 * t / 4.0));
    long v = 83000L + (long)(f * 2280.0);
    if (v > 8388607L) v = 8388607L;
    return v;
  }
  void set_gain(uint8_t gain) { gain_ = gain; }

 private:
  uint8_t gain_ = 128;
};
