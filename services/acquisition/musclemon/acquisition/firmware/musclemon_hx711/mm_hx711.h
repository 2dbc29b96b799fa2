// musclemon's own HX711 driver: two GPIO pins bit-banged, channel A at gain 128 only.
//
// The HX711 (Avia Semiconductor datasheet, "Serial Interface") pulls DOUT low when a conversion is
// ready; each rising edge of PD_SCK then shifts out one bit, MSB first, 24 bits of two's complement.
// The 25th pulse pulls DOUT high again and selects channel A, gain 128 for the next conversion (26:
// B/32, 27: A/64). PD_SCK held high for more than 60 us powers the chip down; taking it low again
// resets it (channel A, gain 128) and it settles for 4 conversion periods before data is ready.
//
// Only the Arduino pin API is used (pinMode, digitalWrite, digitalRead, delayMicroseconds), so the
// host shim in ../host can run this same code against a modelled chip.
#pragma once

#include <Arduino.h>
#include <stdint.h>

#define MM_HX711_BITS 24
#define MM_HX711_PULSES_A128 25  // 24 data bits + 1: next conversion on channel A, gain 128
#define MM_HX711_POWER_DOWN_US 100  // > 60 us of SCK high powers the chip down

struct mm_hx711 {
  uint8_t dout;
  uint8_t sck;
};

// Power the chip down and up again (a chip that stopped converting gets a reset).
static inline void mm_hx711_power_cycle(const mm_hx711* h) {
  digitalWrite(h->sck, HIGH);
  delayMicroseconds(MM_HX711_POWER_DOWN_US);
  digitalWrite(h->sck, LOW);
}

static inline void mm_hx711_begin(mm_hx711* h, uint8_t dout_pin, uint8_t sck_pin) {
  h->dout = dout_pin;
  h->sck = sck_pin;
  pinMode(dout_pin, INPUT);
  pinMode(sck_pin, OUTPUT);
  // A reset of the board (not of the HX711) may have cut a word short: the chip would go on from
  // the middle of it. A power cycle starts it afresh; data is ready 4 periods later.
  mm_hx711_power_cycle(h);
}

// DOUT low: a conversion is waiting to be clocked out.
static inline bool mm_hx711_ready(const mm_hx711* h) { return digitalRead(h->dout) == LOW; }

// Sign-extend a 24-bit two's complement value.
static inline int32_t mm_hx711_sign_extend(uint32_t raw) {
  raw &= 0xFFFFFFUL;
  return (raw & 0x800000UL) ? (int32_t)(raw | 0xFF000000UL) : (int32_t)raw;
}

// Clock out one conversion (call only when ready): 25 pulses, so the next one is channel A, gain 128.
static inline int32_t mm_hx711_read(const mm_hx711* h) {
  uint32_t raw = 0;
  for (uint8_t i = 0; i < MM_HX711_PULSES_A128; i++) {
    // An interrupt inside a pulse could stretch SCK high past 60 us and power the chip down
    // mid-word; interrupts stay enabled between pulses so the UART's receiver never overruns.
    noInterrupts();
    digitalWrite(h->sck, HIGH);
    delayMicroseconds(1);  // DOUT settles within 0.1 us of the rising edge
    uint8_t bit = (uint8_t)digitalRead(h->dout);
    digitalWrite(h->sck, LOW);
    interrupts();
    delayMicroseconds(1);
    if (i < MM_HX711_BITS) raw = (raw << 1) | bit;
  }
  return mm_hx711_sign_extend(raw);
}

