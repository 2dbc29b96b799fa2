// uno_hx711_emu: an Arduino Uno (ATmega328P at 16 MHz) under simavr, running the bedside firmware's
// ELF unchanged, with a modelled HX711 on its pins and UART0 on a pseudo-terminal.
//
//   uno_hx711_emu [--link PATH] [--hx711-rate-hz 10|80] [--speed X] [--duration-s S]
//                 [--counts-fd FD] [--control-fd FD] FIRMWARE.elf
//
// The HX711 (Avia Semiconductor datasheet): DOUT on Arduino pin 2 (PD2), PD_SCK on pin 3 (PD3).
// It converts at 10 or 80 Hz (its RATE pin; other rates stand for a faster ADC on the same two
// wires, for measuring the firmware's limits); when a conversion is ready DOUT falls; each rising
// edge of SCK shifts out the next of 24 bits, MSB first; the 25th pulse raises DOUT (26 and 27
// select another channel/gain for the next conversion, counted); SCK held high for more than 60 us
// powers it down, and SCK low again resets it, with 4 conversion periods of settling. The value of
// conversion k is the k-th little-endian int32 read from --counts-fd (the simulated patient's force
// through the load-cell calibration, written by musclemon.simulate.uno); at end of input the last
// value holds.
//
// UART0 goes to a pty in raw mode (its slave path printed, and --link symlinked to it). Pin 8 (PB0)
// is the firmware's loop marker: high while loop() runs. Time runs at --speed emulated seconds per
// wall second (1 real time, 0 as fast as possible).
//
// --control-fd (text lines): "stuck MS" (DOUT never falls for MS emulated ms), "reset" (the AVR's
// reset pin), "stats" (print a stats line, restart the window maxima), "peek" (print it, keep the
// window), "quit".
//
// stdout (one event per line; simavr's own messages go to stderr):
//   ready <pty> <link|->
//   R <conversion> <counts> <cycle>     a conversion clocked out in full (25 pulses, the 25th ended
//                                        as a read's: SCK low again before it powered the chip down)
//   B <cycle>                            the AVR was reset (the firmware boots again)
//   stats key=value ...                  on "stats" and at exit
#include <errno.h>
#include <fcntl.h>
#include <pty.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"

#define F_CPU_HZ 16000000UL
#define POWER_DOWN_CYCLES (60UL * 16UL)  // SCK high > 60 us
#define SETTLE_PERIODS 4                 // datasheet: 50 ms at 80 Hz, 400 ms at 10 Hz
#define TICK_CYCLES 1600UL               // 100 us: pty, control and pacing checks
#define UCSR0A 0xC0
#define UBRR0L 0xC4
#define UBRR0H 0xC5
#define U2X0 1
#define RAM_START 0x100
#define PIND_ADDR 0x29
#define STACK_PAINT 0xA5

static avr_t* g_avr;
static FILE* g_events;
static volatile sig_atomic_t g_quit = 0;
static int g_reset_pending = 0;
// avr_reset() sets the AVR's cycle counter back to 0; the board's time goes on.
static avr_cycle_count_t g_cycle_base = 0;

static avr_cycle_count_t now_cycles(void) { return g_cycle_base + g_avr->cycle; }

// ---- the HX711 ----------------------------------------------------------------------------------

static struct {
  avr_irq_t* dout;
  avr_cycle_count_t period;  // cycles per conversion
  avr_cycle_count_t next_conv;  // board time of the next conversion (while powered)
  int powered;
  int sck;
  int ready;        // DOUT low: a conversion waits to be read
  int pulses;       // SCK rising edges since DOUT fell
  int word_done;    // the 25th edge came and SCK is still high: a read's pulse, or a power-down's
  uint64_t done_conv;   // that word's conversion and value (a new conversion may come before SCK falls)
  int32_t done_value;
  int32_t value;    // the conversion being clocked out
  uint64_t conv;    // conversions completed
  uint64_t read_conv;
  int32_t last_counts;
  int counts_fd;
  avr_cycle_count_t stuck_until;
  // Counters
  uint64_t reads, overwritten, collisions, power_downs, stuck_conversions, other_gain, counts_eof;
} hx;

static int32_t next_counts(void) {
  unsigned char b[4];
  size_t got = 0;
  while (hx.counts_fd >= 0 && got < 4) {
    ssize_t n = read(hx.counts_fd, b + got, 4 - got);
    if (n > 0) {
      got += (size_t)n;
    } else if (n < 0 && errno == EINTR) {
      continue;
    } else {
      hx.counts_fd = -1;  // end of input: hold the last value
      hx.counts_eof++;
    }
  }
  if (got == 4) hx.last_counts = (int32_t)((uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 |
                                           (uint32_t)b[3] << 24);
  return hx.last_counts;
}

static void set_dout(int level) { avr_raise_irq(hx.dout, level ? 1 : 0); }

static avr_cycle_count_t hx_convert(avr_t* avr, avr_cycle_count_t when, void* param) {
  (void)param;
  (void)avr;
  if (!hx.powered) return 0;
  hx.next_conv = g_cycle_base + when + hx.period;
  if (g_cycle_base + when < hx.stuck_until) {
    hx.stuck_conversions++;
    return when + hx.period;
  }
  if (hx.pulses > 0 && hx.pulses < 25) {
    hx.collisions++;  // the host is clocking the previous one out: that one stays
    return when + hx.period;
  }
  if (hx.ready) hx.overwritten++;
  if (hx.pulses != 0 && hx.pulses != 25) hx.other_gain++;
  hx.value = next_counts();
  hx.conv++;
  hx.ready = 1;
  hx.pulses = 0;
  set_dout(0);
  return when + hx.period;
}

static avr_cycle_count_t hx_power_down(avr_t* avr, avr_cycle_count_t when, void* param) {
  (void)when;
  (void)param;
  if (!hx.sck || !hx.powered) return 0;
  // A word cut at its 24th pulse by a reset of the AVR is ended by the power cycle the firmware starts
  // with: that edge is not a read (the firmware uses no value of it), so it is not reported as one.
  hx.word_done = 0;
  hx.powered = 0;
  hx.ready = 0;
  hx.pulses = 0;
  hx.power_downs++;
  avr_cycle_timer_cancel(avr, hx_convert, NULL);
  set_dout(1);
  return 0;
}

static void hx_power_up(avr_t* avr) {
  hx.powered = 1;
  hx.ready = 0;
  hx.pulses = 0;
  set_dout(1);
  avr_cycle_timer_cancel(avr, hx_convert, NULL);
  avr_cycle_timer_register(avr, SETTLE_PERIODS * hx.period, hx_convert, NULL);
  hx.next_conv = now_cycles() + SETTLE_PERIODS * hx.period;
}

static uint64_t g_loop_reads;  // conversions read since the loop marker last rose

static void hx_sck(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  (void)param;
  int level = value & 1;
  if (level == hx.sck) return;
  hx.sck = level;
  avr_t* avr = g_avr;
  if (level) {
    avr_cycle_timer_register(avr, POWER_DOWN_CYCLES, hx_power_down, NULL);
    // No data, or past the 27th pulse: the pulse does nothing.
    if (!hx.powered || (!hx.ready && (hx.pulses == 0 || hx.pulses >= 27))) return;
    hx.pulses++;
    if (hx.pulses <= 24) {
      set_dout((int)(((uint32_t)hx.value >> (24 - hx.pulses)) & 1u));
    } else if (hx.pulses == 25) {
      set_dout(1);
      hx.ready = 0;
      hx.word_done = 1;  // a read once SCK falls (hx_power_down withdraws it if SCK stays high)
      hx.done_conv = hx.conv - 1;
      hx.done_value = hx.value;
    }
  } else {
    avr_cycle_timer_cancel(avr, hx_power_down, NULL);
    if (hx.word_done) {
      hx.word_done = 0;
      hx.reads++;
      g_loop_reads++;
      fprintf(g_events, "R %llu %ld %llu\n", (unsigned long long)hx.done_conv, (long)hx.done_value,
              (unsigned long long)now_cycles());
    }
    if (!hx.powered) hx_power_up(avr);  // SCK low after a power-down: reset, settle, convert
  }
}

// ---- the loop marker (pin 8) --------------------------------------------------------------------

static struct {
  int level;
  avr_cycle_count_t rise;
  uint64_t loops;
  avr_cycle_count_t busy_max, period_max, sample_busy_max, window_busy_max, window_period_max;
  avr_cycle_count_t window_sample_busy_max;
} lp;

static void loop_marker(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  (void)param;
  int level = value & 1;
  if (level == lp.level) return;
  lp.level = level;
  avr_cycle_count_t now = now_cycles();
  if (level) {
    if (lp.rise) {
      avr_cycle_count_t period = now - lp.rise;
      if (period > lp.period_max) lp.period_max = period;
      if (period > lp.window_period_max) lp.window_period_max = period;
    }
    lp.rise = now;
    g_loop_reads = 0;
  } else if (lp.rise) {
    avr_cycle_count_t busy = now - lp.rise;
    lp.loops++;
    if (busy > lp.busy_max) lp.busy_max = busy;
    if (busy > lp.window_busy_max) lp.window_busy_max = busy;
    if (g_loop_reads) {
      if (busy > lp.sample_busy_max) lp.sample_busy_max = busy;
      if (busy > lp.window_sample_busy_max) lp.window_sample_busy_max = busy;
    }
  }
}

// ---- UART0 <-> pty ------------------------------------------------------------------------------

static struct {
  int master, slave;
  char path[128];
  int rx_full;
  unsigned char rx[256];
  size_t rx_len, rx_pos;
  unsigned char tx[8192];
  size_t tx_len;
  avr_irq_t* input;
  uint64_t tx_bytes, rx_bytes, tx_dropped, window_tx_bytes;
} up;

static void pty_flush(void) {
  size_t done = 0;
  while (done < up.tx_len) {
    ssize_t n = write(up.master, up.tx + done, up.tx_len - done);
    if (n <= 0) break;  // the host is not reading: keep the rest, up to the buffer
    done += (size_t)n;
  }
  memmove(up.tx, up.tx + done, up.tx_len - done);
  up.tx_len -= done;
}

static void uart_out(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  (void)param;
  up.tx_bytes++;
  up.window_tx_bytes++;
  if (up.tx_len == sizeof up.tx) {
    up.tx_dropped++;  // a USB-serial bridge nobody reads loses bytes too
    return;
  }
  up.tx[up.tx_len++] = (unsigned char)value;
  if (value == '\n' || up.tx_len > 64) pty_flush();
}

static void uart_xoff(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  (void)param;
  up.rx_full = value != 0;
}

static void uart_xon(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  (void)param;
  if (value) up.rx_full = 0;
}

static void pty_poll(void) {
  if (up.tx_len) pty_flush();
  if (up.rx_pos == up.rx_len) {
    up.rx_pos = up.rx_len = 0;
    ssize_t n = read(up.master, up.rx, sizeof up.rx);
    if (n > 0) up.rx_len = (size_t)n;
  }
  while (!up.rx_full && up.rx_pos < up.rx_len) {
    up.rx_bytes++;
    avr_raise_irq(up.input, up.rx[up.rx_pos++]);
  }
}

static int pty_open(const char* link) {
  if (openpty(&up.master, &up.slave, up.path, NULL, NULL) != 0) {
    fprintf(stderr, "uno_hx711_emu: openpty failed: %s\n", strerror(errno));
    return -1;
  }
  // A byte pipe like a USB CDC port: no echo, no newline translation. The slave stays open here,
  // so output written while no host has the port open waits in the pty instead of failing.
  struct termios t;
  tcgetattr(up.slave, &t);
  cfmakeraw(&t);
  tcsetattr(up.slave, TCSANOW, &t);
  fcntl(up.master, F_SETFL, fcntl(up.master, F_GETFL) | O_NONBLOCK);
  if (link) {
    char tmp[4200];
    snprintf(tmp, sizeof tmp, "%s.new", link);
    unlink(tmp);
    if (symlink(up.path, tmp) != 0 || rename(tmp, link) != 0) {
      fprintf(stderr, "uno_hx711_emu: cannot link %s to %s: %s\n", link, up.path, strerror(errno));
      return -1;
    }
  }
  return 0;
}

// ---- stack high-water mark ----------------------------------------------------------------------

static uint16_t g_ram_used_static;  // .data + .bss

static void paint_stack(void) {
  // Below the stack pointer and above .bss nothing has been written yet: fill it with a pattern.
  uint16_t sp = (uint16_t)(g_avr->data[0x5D] | (g_avr->data[0x5E] << 8));
  uint16_t from = (uint16_t)(RAM_START + g_ram_used_static);
  for (uint32_t a = from; a < sp && a <= g_avr->ramend; a++) g_avr->data[a] = STACK_PAINT;
}

static unsigned ram_used_max(void) {
  uint32_t a = RAM_START + g_ram_used_static;
  while (a <= g_avr->ramend && g_avr->data[a] == STACK_PAINT) a++;
  return (unsigned)(g_ram_used_static + (g_avr->ramend + 1 - a));
}

// ---- control, stats, pacing ---------------------------------------------------------------------

static int g_control_fd = -1;
static char g_ctl[256];
static size_t g_ctl_len;
static avr_cycle_count_t g_window_start;
static avr_cycle_count_t g_boot_cycle;
static uint64_t g_resets;

static unsigned long uart_byte_cycles(void) {
  // 8N1: 10 bits of (UBRR + 1) * 16 cycles, or * 8 with U2X (what the Arduino core sets).
  unsigned ubrr = g_avr->data[UBRR0L] | ((g_avr->data[UBRR0H] & 0x0F) << 8);
  unsigned div = (g_avr->data[UCSR0A] & (1 << U2X0)) ? 8 : 16;
  return 10UL * (ubrr + 1UL) * div;
}

static void print_stats(int new_window) {
  avr_cycle_count_t now = now_cycles();
  avr_cycle_count_t window = now - g_window_start;
  fprintf(g_events,
          "stats cycles=%llu window_cycles=%llu conversions=%llu reads=%llu overwritten=%llu collisions=%llu "
          "power_downs=%llu stuck_conversions=%llu other_gain=%llu counts_eof=%llu loops=%llu "
          "loop_busy_max_cycles=%llu loop_period_max_cycles=%llu sample_loop_busy_max_cycles=%llu "
          "window_loop_busy_max_cycles=%llu window_loop_period_max_cycles=%llu "
          "window_sample_loop_busy_max_cycles=%llu uart_tx_bytes=%llu uart_rx_bytes=%llu uart_tx_dropped=%llu "
          "window_uart_tx_bytes=%llu uart_byte_cycles=%lu ram_static_bytes=%u ram_used_max_bytes=%u resets=%llu\n",
          (unsigned long long)now, (unsigned long long)window, (unsigned long long)hx.conv,
          (unsigned long long)hx.reads, (unsigned long long)hx.overwritten, (unsigned long long)hx.collisions,
          (unsigned long long)hx.power_downs, (unsigned long long)hx.stuck_conversions,
          (unsigned long long)hx.other_gain, (unsigned long long)hx.counts_eof, (unsigned long long)lp.loops,
          (unsigned long long)lp.busy_max, (unsigned long long)lp.period_max,
          (unsigned long long)lp.sample_busy_max, (unsigned long long)lp.window_busy_max,
          (unsigned long long)lp.window_period_max, (unsigned long long)lp.window_sample_busy_max,
          (unsigned long long)up.tx_bytes, (unsigned long long)up.rx_bytes, (unsigned long long)up.tx_dropped,
          (unsigned long long)up.window_tx_bytes, uart_byte_cycles(), (unsigned)g_ram_used_static,
          ram_used_max(), (unsigned long long)g_resets);
  fflush(g_events);
  if (!new_window) return;
  g_window_start = now;
  lp.window_busy_max = lp.window_period_max = lp.window_sample_busy_max = 0;
  up.window_tx_bytes = 0;
}

static void control_line(char* line) {
  double ms = 0;
  if (sscanf(line, "stuck %lf", &ms) == 1) {
    hx.stuck_until = now_cycles() + (avr_cycle_count_t)(ms * 1e-3 * F_CPU_HZ);
  } else if (strcmp(line, "reset") == 0) {
    g_reset_pending = 1;  // not inside a cycle timer: avr_run() would restore the old PC after it
  } else if (strcmp(line, "stats") == 0) {
    print_stats(1);
  } else if (strcmp(line, "peek") == 0) {
    print_stats(0);
  } else if (strcmp(line, "quit") == 0) {
    g_quit = 1;
  } else if (line[0]) {
    fprintf(stderr, "uno_hx711_emu: unknown control line %s\n", line);
  }
}

static void control_poll(void) {
  if (g_control_fd < 0) return;
  for (;;) {
    char c;
    ssize_t n = read(g_control_fd, &c, 1);
    if (n == 0) {
      g_quit = 1;  // whoever controls us went away
      return;
    }
    if (n < 0) return;
    if (c == '\n') {
      g_ctl[g_ctl_len] = '\0';
      control_line(g_ctl);
      g_ctl_len = 0;
    } else if (g_ctl_len < sizeof g_ctl - 1) {
      g_ctl[g_ctl_len++] = c;
    }
  }
}

static avr_cycle_count_t tick(avr_t* avr, avr_cycle_count_t when, void* param);

// The reset pin: the AVR starts over, the HX711 (another chip) keeps its own schedule.
static void reset_avr(void) {
  g_cycle_base += g_avr->cycle;
  avr_reset(g_avr);  // also clears every cycle timer
  avr_extint_set_strict_lvl_trig(g_avr, 0, 0);
  avr_extint_set_strict_lvl_trig(g_avr, 1, 0);
  up.rx_full = 0;
  lp.rise = 0;
  g_resets++;
  // The reset cleared PIND, but DOUT's IRQ still holds its level (and only notifies on a change):
  // put the HX711's DOUT back on the pin, or the firmware would read a conversion that is not there.
  if (hx.dout->value) g_avr->data[PIND_ADDR] |= (1 << 2);
  else g_avr->data[PIND_ADDR] &= (uint8_t)~(1 << 2);
  avr_cycle_timer_register(g_avr, TICK_CYCLES, tick, NULL);
  if (hx.powered) {
    avr_cycle_count_t now = now_cycles();
    avr_cycle_timer_register(g_avr, hx.next_conv > now ? hx.next_conv - now : 1, hx_convert, NULL);
  }
  paint_stack();
  fprintf(g_events, "B %llu\n", (unsigned long long)now_cycles());
}

static double g_speed = 1.0;
static struct timespec g_wall0;

static double wall_s(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)(t.tv_sec - g_wall0.tv_sec) + 1e-9 * (double)(t.tv_nsec - g_wall0.tv_nsec);
}

static avr_cycle_count_t tick(avr_t* avr, avr_cycle_count_t when, void* param) {
  (void)param;
  pty_poll();
  control_poll();
  fflush(g_events);
  if (g_speed > 0) {
    double ahead_s = (double)(g_cycle_base + avr->cycle - g_boot_cycle) / F_CPU_HZ / g_speed - wall_s();
    if (ahead_s > 0.002) {  // sleep in steps the OS can honour
      struct timespec ts = {(time_t)ahead_s, (long)((ahead_s - (double)(time_t)ahead_s) * 1e9)};
      nanosleep(&ts, NULL);
    }
  }
  return when + TICK_CYCLES;
}

static void on_signal(int sig) {
  (void)sig;
  g_quit = 1;
}

static void quiet_logger(avr_t* avr, const int level, const char* format, va_list ap) {
  (void)avr;
  if (level <= LOG_WARNING) vfprintf(stderr, format, ap);
}

int main(int argc, char** argv) {
  const char* link = NULL;
  const char* elf = NULL;
  double rate_hz = 80.0, duration_s = 0;
  hx.counts_fd = 0;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--link") && i + 1 < argc) link = argv[++i];
    else if (!strcmp(argv[i], "--hx711-rate-hz") && i + 1 < argc) rate_hz = atof(argv[++i]);
    else if (!strcmp(argv[i], "--speed") && i + 1 < argc) g_speed = atof(argv[++i]);
    else if (!strcmp(argv[i], "--duration-s") && i + 1 < argc) duration_s = atof(argv[++i]);
    else if (!strcmp(argv[i], "--counts-fd") && i + 1 < argc) hx.counts_fd = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--control-fd") && i + 1 < argc) g_control_fd = atoi(argv[++i]);
    else if (argv[i][0] != '-' && !elf) elf = argv[i];
    else {
      fprintf(stderr, "uno_hx711_emu: unknown argument %s\n", argv[i]);
      return 2;
    }
  }
  if (!elf || !(rate_hz >= 1 && rate_hz <= 100000) || g_speed < 0) {
    fprintf(stderr, "usage: uno_hx711_emu [--link PATH] [--hx711-rate-hz 10|80] [--speed X] [--duration-s S] "
                    "[--counts-fd FD] [--control-fd FD] FIRMWARE.elf\n");
    return 2;
  }
  // Our events keep stdout; simavr's own chatter (printf) goes to stderr.
  int events_fd = dup(1);
  dup2(2, 1);
  g_events = fdopen(events_fd, "w");
  avr_global_logger_set(quiet_logger);
  signal(SIGTERM, on_signal);
  signal(SIGINT, on_signal);
  signal(SIGPIPE, SIG_IGN);
  if (g_control_fd >= 0) fcntl(g_control_fd, F_SETFL, fcntl(g_control_fd, F_GETFL) | O_NONBLOCK);

  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  if (elf_read_firmware(elf, &fw) != 0) {
    fprintf(stderr, "uno_hx711_emu: cannot read firmware %s\n", elf);
    return 1;
  }
  g_avr = avr_make_mcu_by_name("atmega328p");
  if (!g_avr) {
    fprintf(stderr, "uno_hx711_emu: simavr has no atmega328p\n");
    return 1;
  }
  avr_init(g_avr);
  fw.frequency = F_CPU_HZ;
  avr_load_firmware(g_avr, &fw);
  g_ram_used_static = (uint16_t)(fw.datasize + fw.bsssize);
  // INT0/INT1 sit on DOUT and SCK, low most of the time; simavr's strict level trigger polls them
  // every cycle even though the firmware never enables them (EIMSK = 0): off, for real-time speed.
  avr_extint_set_strict_lvl_trig(g_avr, 0, 0);
  avr_extint_set_strict_lvl_trig(g_avr, 1, 0);

  uint32_t flags = 0;
  avr_ioctl(g_avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);  // our pty is the console; no usleep
  avr_ioctl(g_avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  if (pty_open(link) != 0) return 1;
  up.input = avr_io_getirq(g_avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out, NULL);
  avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff, NULL);
  avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon, NULL);

  hx.dout = avr_io_getirq(g_avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2);
  hx.period = (avr_cycle_count_t)(F_CPU_HZ / rate_hz + 0.5);
  avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 3), hx_sck, NULL);
  avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0), loop_marker, NULL);
  hx_power_up(g_avr);  // powered with the board
  avr_cycle_timer_register(g_avr, TICK_CYCLES, tick, NULL);
  paint_stack();

  fprintf(g_events, "ready %s %s\n", up.path, link ? link : "-");
  fflush(g_events);
  clock_gettime(CLOCK_MONOTONIC, &g_wall0);
  g_boot_cycle = g_avr->cycle;
  avr_cycle_count_t end = duration_s > 0 ? (avr_cycle_count_t)(duration_s * F_CPU_HZ) : 0;
  int state = cpu_Running;
  while (!g_quit && state != cpu_Done && state != cpu_Crashed) {
    state = avr_run(g_avr);
    if (g_reset_pending) {
      g_reset_pending = 0;
      reset_avr();
    }
    if (end && now_cycles() >= end) break;
  }
  pty_flush();
  print_stats(0);
  if (state == cpu_Crashed) fprintf(stderr, "uno_hx711_emu: the firmware crashed at pc 0x%x\n", g_avr->pc);
  if (link) unlink(link);
  return state == cpu_Crashed ? 1 : 0;
}
