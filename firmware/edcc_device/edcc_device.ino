// edcc serial protocol, device side: a reference sketch for an Arduino-compatible MCU
// (written for a Teensy 4.x: USB CDC serial, hardware quadrature via the Encoder library,
// PWM + direction pin to a motor amplifier per axis). NUM_AXES 1 (the default) is a device of
// protocol version 2, one axis; NUM_AXES 3 one of version 3, three axes (N-axis frames).
//
// *** UNTESTED ON HARDWARE. *** It follows the spec the emulator and sim_device run, whose one
// implementation (edcc_ros/core/device/loop.py, DeviceLoop) is tested against the driver;
// check every pin, sign and scale on the bench with the motor unloaded, and keep a hardware
// emergency stop within reach.
//
// Protocol: docs/serial-protocol.md; what acts over each interval: its "Device-side timing".
// Frames: A5 5A TYPE LEN PAYLOAD CRC16(LE), CRC-16/CCITT-FALSE over TYPE LEN PAYLOAD, all
// fields little-endian.

#include <Encoder.h>

// ---- board set-up (change for your hardware) -------------------------------------------
#ifndef NUM_AXES
#define NUM_AXES 1
#endif
static_assert(NUM_AXES == 1 || NUM_AXES == 3, "pin tables for 1 or 3 axes: extend them");
// Per axis: quadrature encoder (x4 decoding by Encoder), sign-magnitude amplifier input.
#if NUM_AXES == 1
Encoder encoder[NUM_AXES] = {Encoder(2, 3)};
const int PIN_PWM[NUM_AXES] = {9}, PIN_DIR[NUM_AXES] = {8};
#else
Encoder encoder[NUM_AXES] = {Encoder(2, 3), Encoder(4, 5), Encoder(14, 15)};
const int PIN_PWM[NUM_AXES] = {9, 10, 22}, PIN_DIR[NUM_AXES] = {8, 11, 23};
#endif
const int PIN_ENABLE = 7;                 // amplifier enable (every axis), active high
const int PIN_FAULT = 6;                  // amplifier fault output (any axis), active low
const uint16_t SAMPLE_PERIOD_US = 1000;   // the only period this firmware accepts
const uint16_t DEFAULT_WATCHDOG_MS = 50, MAX_WATCHDOG_MS = 1000;
const int PWM_BITS = 12;

// ---- protocol constants ------------------------------------------------------------------
const uint8_t VERSION = NUM_AXES == 1 ? 2 : 3;   // the highest version this device speaks
const uint8_t HELLO = 0x01, COMMAND = 0x02, GOODBYE = 0x03, HELLO_ACK = 0x81, SAMPLE = 0x82;
const uint8_t COMMAND_N = 0x04, LIMITS = 0x05, HELLO_ACK_N = 0x83, SAMPLE_N = 0x84;
const uint8_t FLAG_ENABLE = 0x01, FLAG_TIMED = 0x02;
const uint8_t ST_ENABLED = 0x01, ST_WATCHDOG = 0x02, ST_FAULT = 0x04, ST_RX_ERROR = 0x08,
              ST_MISSED = 0x10, ST_LATE = 0x20, ST_LIMITED = 0x40;
const uint16_t TIMED_WINDOW = 8;   // apply_at at most this far ahead; slot = apply_at % 8

bool streaming = false, enabled = false, tripped = false, rx_error = false;
bool timed = false, missed = false, late = false;   // missed/late: flags for the next SAMPLE
bool limited = false;                               // v3: a command clipped to LIMITS
uint8_t session = 0;                                // protocol version in use, 0 if none
int16_t command[NUM_AXES], applied[NUM_AXES];       // command: the held one
int16_t limit[NUM_AXES];                            // v3 LIMITS, 32767 from each HELLO
uint16_t sample_seq = 0, last_cmd_seq = 0, watchdog_ms = DEFAULT_WATCHDOG_MS;
uint32_t last_cmd_us = 0, next_tick_us = 0;

// Timed commands waiting for their tick, indexed by apply_at % 8: the window is 8 consecutive
// seqs, so two commands in it never share a slot, and a newer one for the same apply_at
// replaces (supersedes) the older as the protocol asks. One slot holds every axis's command.
struct Pending { bool valid; uint16_t apply_at; int16_t value[NUM_AXES]; };
Pending pending[TIMED_WINDOW];

void clear_pending() {
  timed = false;
  for (auto &s : pending) s.valid = false;
}

uint16_t crc16(const uint8_t *p, size_t n, uint16_t crc = 0xFFFF) {
  while (n--) {
    crc ^= (uint16_t)(*p++) << 8;
    for (int i = 0; i < 8; i++) crc = (crc & 0x8000) ? (crc << 1) ^ 0x1021 : crc << 1;
  }
  return crc;
}

void send_frame(uint8_t type, const uint8_t *payload, uint8_t len) {
  uint8_t buf[4 + 48 + 2] = {0xA5, 0x5A, type, len};
  memcpy(buf + 4, payload, len);
  uint16_t crc = crc16(buf + 2, 2 + len);
  buf[4 + len] = crc & 0xFF;
  buf[5 + len] = crc >> 8;
  Serial.write(buf, 6 + len);
}

void put16(uint8_t *p, uint16_t v) { p[0] = v; p[1] = v >> 8; }
void put32(uint8_t *p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = v >> (8 * i); }
uint16_t get16(const uint8_t *p) { return p[0] | (p[1] << 8); }

void drive(const int16_t *u) {  // the only function that touches the motors
  bool any = false;
  for (int j = 0; j < NUM_AXES; j++) {
    digitalWrite(PIN_DIR[j], u[j] < 0);
    analogWrite(PIN_PWM[j], (uint32_t)abs((int32_t)u[j]) * ((1 << PWM_BITS) - 1) / 32767);
    any = any || u[j] != 0;
  }
  digitalWrite(PIN_ENABLE, any);
}

// applied = 0 too: the first SAMPLE after a HELLO must report the zero the motor really had.
void stop_streaming() {
  streaming = enabled = missed = late = limited = false;
  session = 0;
  for (int j = 0; j < NUM_AXES; j++) command[j] = applied[j] = 0;
  clear_pending();
  drive(applied);
}

// A COMMAND or COMMAND_N: one ENABLE and one apply_at for every axis.
void take_command(uint16_t seq, uint8_t flags, uint16_t apply_at, const uint8_t *values,
                  uint32_t now) {
  last_cmd_seq = seq;
  enabled = flags & FLAG_ENABLE;
  int16_t value[NUM_AXES];
  for (int j = 0; j < NUM_AXES; j++) {
    int16_t u = enabled ? constrain((int16_t)get16(values + 2 * j), -32767, 32767) : 0;
    if (session >= 3 && (u > limit[j] || u < -limit[j])) {
      u = u > 0 ? limit[j] : -limit[j];
      limited = true;
    }
    value[j] = u;
  }
  if (flags & FLAG_TIMED) {
    // sample_seq is the next SAMPLE's: the earliest tick a command can still act at.
    if ((uint16_t)(apply_at - sample_seq) < TIMED_WINDOW) {
      Pending &slot = pending[apply_at % TIMED_WINDOW];
      slot.valid = true;
      slot.apply_at = apply_at;
      memcpy(slot.value, value, sizeof(value));
      timed = true;
    } else {
      late = true;   // its tick has passed (or beyond the window): dropped, never applied
    }
  } else {
    // A held command (zero, disable, a host without timing) must act at the next tick,
    // whatever timed commands were still queued.
    clear_pending();
    memcpy(command, value, sizeof(value));
  }
  last_cmd_us = now;   // every valid COMMAND feeds the watchdog, even a late one
  tripped = false;
}

void handle(uint8_t type, const uint8_t *p) {
  uint32_t now = micros();
  if (type == HELLO) {
    uint16_t period = get16(p + 1), wd = get16(p + 3);
    wd = wd ? min(wd, MAX_WATCHDOG_MS) : DEFAULT_WATCHDOG_MS;
    // Version 3 to a host of 3 or more; version 2 only with one axis (serial-protocol.md,
    // "Version negotiation"). A host of 2 reads only HELLO_ACK, so it gets that one.
    bool v3 = VERSION >= 3 && p[0] >= 3;
    uint8_t serves = v3 ? 3 : (p[0] == 2 && NUM_AXES == 1) ? 2 : 0;
    uint8_t ack[6] = {serves ? serves : VERSION};
    put16(ack + 1, SAMPLE_PERIOD_US);
    put16(ack + 3, wd);
    ack[5] = NUM_AXES;
    send_frame(v3 ? HELLO_ACK_N : HELLO_ACK, ack, v3 ? 6 : 5);
    stop_streaming();
    if (!serves || period != SAMPLE_PERIOD_US) return;  // answer, stay silent
    session = serves;
    for (int j = 0; j < NUM_AXES; j++) limit[j] = 32767;
    watchdog_ms = wd;
    streaming = true;
    sample_seq = 0;
    tripped = false;
    last_cmd_us = now;
    next_tick_us = now + SAMPLE_PERIOD_US;
  } else if (type == COMMAND && NUM_AXES == 1) {
    take_command(get16(p), p[2], get16(p + 5), p + 3, now);
  } else if (type == COMMAND_N && session >= 3) {
    take_command(get16(p), p[2], get16(p + 3), p + 5, now);
  } else if (type == LIMITS && session >= 3) {
    for (int j = 0; j < NUM_AXES; j++) limit[j] = min(get16(p + 2 * j), (uint16_t)32767);
  } else if (type == GOODBYE) {
    stop_streaming();
  } else {
    rx_error = true;   // a frame for another axis count, or outside a session
  }
}

// Incremental parser with resynchronisation: on a bad frame drop one byte and rescan.
uint8_t rx[64];
size_t rx_len = 0;

uint8_t expected_len(uint8_t type) {
  if (VERSION >= 3 && type == COMMAND_N) return 5 + 2 * NUM_AXES;
  if (VERSION >= 3 && type == LIMITS) return 2 * NUM_AXES;
  return type == HELLO ? 5 : type == COMMAND ? 7 : type == GOODBYE ? 0 : 0xFF;
}

void parse() {
  while (Serial.available() && rx_len < sizeof(rx)) rx[rx_len++] = Serial.read();
  for (;;) {
    size_t i = 0;
    while (i + 1 < rx_len && !(rx[i] == 0xA5 && rx[i + 1] == 0x5A)) i++;
    if (i + 1 >= rx_len) i = (rx_len && rx[rx_len - 1] == 0xA5) ? rx_len - 1 : rx_len;
    memmove(rx, rx + i, rx_len - i);
    rx_len -= i;
    if (rx_len < 4) return;
    uint8_t len = rx[3];
    if (expected_len(rx[2]) != len) { rx_error = true; memmove(rx, rx + 1, --rx_len); continue; }
    if (rx_len < 6u + len) return;
    uint16_t crc = rx[4 + len] | (rx[5 + len] << 8);
    if (crc16(rx + 2, 2 + len) != crc) { rx_error = true; memmove(rx, rx + 1, --rx_len); continue; }
    handle(rx[2], rx + 4);
    memmove(rx, rx + 6 + len, rx_len - 6 - len);
    rx_len -= 6 + len;
  }
}

// The command over the interval this tick begins (spec: "The command for [j, j+1]").
void decide(int16_t *due) {
  if (!timed) {   // held mode: the last held command (0 from the HELLO on)
    memcpy(due, command, sizeof(command));
    return;
  }
  // Timed mode: only the command computed for this interval may act over it; without one,
  // zero does no work, where holding the previous force could.
  Pending &slot = pending[sample_seq % TIMED_WINDOW];
  if (slot.valid && slot.apply_at == sample_seq) {
    slot.valid = false;
    memcpy(due, slot.value, sizeof(slot.value));
    return;
  }
  missed = enabled && !tripped;   // unanswered: reported in the SAMPLE that ends it
  for (int j = 0; j < NUM_AXES; j++) due[j] = 0;
}

// Spec order: send SAMPLE j, decide [j, j+1], drive it until the next tick.
void tick(uint32_t now) {
  if (!tripped && now - last_cmd_us > (uint32_t)watchdog_ms * 1000) tripped = true;
  bool fault = digitalRead(PIN_FAULT) == LOW;
  uint8_t status = (enabled && !tripped && !fault ? ST_ENABLED : 0) |
                   (tripped ? ST_WATCHDOG : 0) | (fault ? ST_FAULT : 0) |
                   (rx_error ? ST_RX_ERROR : 0) | (missed ? ST_MISSED : 0) |
                   (late ? ST_LATE : 0) | (limited ? ST_LIMITED : 0);
  rx_error = missed = late = limited = false;
  if (session >= 3) {   // seq, t, status, last seq, counts[N], applied[N]
    uint8_t s[9 + 6 * NUM_AXES];
    put16(s, sample_seq);
    put32(s + 2, now);
    s[6] = status;
    put16(s + 7, last_cmd_seq);
    for (int j = 0; j < NUM_AXES; j++) {
      put32(s + 9 + 4 * j, (uint32_t)encoder[j].read());
      put16(s + 9 + 4 * NUM_AXES + 2 * j, (uint16_t)applied[j]);   // over the interval ending
    }
    send_frame(SAMPLE_N, s, sizeof(s));
  } else {
    uint8_t s[15];
    put16(s, sample_seq);
    put32(s + 2, now);
    put32(s + 6, (uint32_t)encoder[0].read());
    put16(s + 10, (uint16_t)applied[0]);   // held over the interval that ends now
    s[12] = status;
    put16(s + 13, last_cmd_seq);
    send_frame(SAMPLE, s, 15);
  }
  int16_t due[NUM_AXES];
  decide(due);
  for (int j = 0; j < NUM_AXES; j++)
    applied[j] = (enabled && !tripped && !fault) ? due[j] : 0;   // held until the next tick
  drive(applied);
  sample_seq++;
}

void setup() {
  for (int j = 0; j < NUM_AXES; j++) pinMode(PIN_DIR[j], OUTPUT);
  pinMode(PIN_ENABLE, OUTPUT);
  pinMode(PIN_FAULT, INPUT_PULLUP);
  analogWriteResolution(PWM_BITS);
  stop_streaming();               // motors off from power-up until a host enables them
  Serial.begin(1000000);
}

void loop() {
  if (!Serial) { stop_streaming(); return; }   // USB gone: zero, wait for the next HELLO
  parse();
  uint32_t now = micros();
  if (streaming && (int32_t)(now - next_tick_us) >= 0) {
    next_tick_us += SAMPLE_PERIOD_US;
    tick(now);
  }
}
