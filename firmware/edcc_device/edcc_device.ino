// edcc serial protocol v2, device side: a reference sketch for an Arduino-compatible MCU
// (written for a Teensy 4.x: USB CDC serial, hardware quadrature via the Encoder library,
// PWM + direction pin to a motor amplifier).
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
const int PIN_ENC_A = 2, PIN_ENC_B = 3;   // quadrature encoder (x4 decoding by Encoder)
const int PIN_PWM = 9, PIN_DIR = 8;       // sign-magnitude amplifier input
const int PIN_ENABLE = 7;                 // amplifier enable, active high
const int PIN_FAULT = 6;                  // amplifier fault output, active low
const uint16_t SAMPLE_PERIOD_US = 1000;   // the only period this firmware accepts
const uint16_t DEFAULT_WATCHDOG_MS = 50, MAX_WATCHDOG_MS = 1000;
const int PWM_BITS = 12;

// ---- protocol constants ------------------------------------------------------------------
const uint8_t VERSION = 2;
const uint8_t HELLO = 0x01, COMMAND = 0x02, GOODBYE = 0x03, HELLO_ACK = 0x81, SAMPLE = 0x82;
const uint8_t FLAG_ENABLE = 0x01, FLAG_TIMED = 0x02;
const uint8_t ST_ENABLED = 0x01, ST_WATCHDOG = 0x02, ST_FAULT = 0x04, ST_RX_ERROR = 0x08,
              ST_MISSED = 0x10, ST_LATE = 0x20;
const uint16_t TIMED_WINDOW = 8;   // apply_at at most this far ahead; slot = apply_at % 8

Encoder encoder(PIN_ENC_A, PIN_ENC_B);

bool streaming = false, enabled = false, tripped = false, rx_error = false;
bool timed = false, missed = false, late = false;   // missed/late: flags for the next SAMPLE
int16_t command = 0, applied = 0;                   // command: the held one
uint16_t sample_seq = 0, last_cmd_seq = 0, watchdog_ms = DEFAULT_WATCHDOG_MS;
uint32_t last_cmd_us = 0, next_tick_us = 0;

// Timed commands waiting for their tick, indexed by apply_at % 8: the window is 8 consecutive
// seqs, so two commands in it never share a slot, and a newer one for the same apply_at
// replaces (supersedes) the older as the protocol asks.
struct Pending { bool valid; uint16_t apply_at; int16_t value; };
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

void drive(int16_t u) {  // the only function that touches the motor
  digitalWrite(PIN_DIR, u < 0);
  analogWrite(PIN_PWM, (uint32_t)abs((int32_t)u) * ((1 << PWM_BITS) - 1) / 32767);
  digitalWrite(PIN_ENABLE, u != 0);
}

// applied = 0 too: the first SAMPLE after a HELLO must report the zero the motor really had.
void stop_streaming() {
  streaming = enabled = missed = late = false;
  command = applied = 0;
  clear_pending();
  drive(0);
}

void handle(uint8_t type, const uint8_t *p) {
  uint32_t now = micros();
  if (type == HELLO) {
    uint16_t period = get16(p + 1), wd = get16(p + 3);
    wd = wd ? min(wd, MAX_WATCHDOG_MS) : DEFAULT_WATCHDOG_MS;
    uint8_t ack[5] = {VERSION};
    put16(ack + 1, SAMPLE_PERIOD_US);
    put16(ack + 3, wd);
    send_frame(HELLO_ACK, ack, 5);
    stop_streaming();
    if (p[0] != VERSION || period != SAMPLE_PERIOD_US) return;  // answer, stay silent
    watchdog_ms = wd;
    streaming = true;
    sample_seq = 0;
    tripped = false;
    last_cmd_us = now;
    next_tick_us = now + SAMPLE_PERIOD_US;
  } else if (type == COMMAND) {
    last_cmd_seq = get16(p);
    enabled = p[2] & FLAG_ENABLE;
    int16_t u = (int16_t)get16(p + 3);
    int16_t value = enabled ? constrain(u, -32767, 32767) : 0;
    uint16_t apply_at = get16(p + 5);
    if (p[2] & FLAG_TIMED) {
      // sample_seq is the next SAMPLE's: the earliest tick a command can still act at.
      if ((uint16_t)(apply_at - sample_seq) < TIMED_WINDOW) {
        pending[apply_at % TIMED_WINDOW] = {true, apply_at, value};
        timed = true;
      } else {
        late = true;   // its tick has passed (or beyond the window): dropped, never applied
      }
    } else {
      // A held command (zero, disable, a host without timing) must act at the next tick,
      // whatever timed commands were still queued.
      clear_pending();
      command = value;
    }
    last_cmd_us = now;   // every valid COMMAND feeds the watchdog, even a late one
    tripped = false;
  } else if (type == GOODBYE) {
    stop_streaming();
  }
}

// Incremental parser with resynchronisation: on a bad frame drop one byte and rescan.
uint8_t rx[64];
size_t rx_len = 0;

uint8_t expected_len(uint8_t type) {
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
int16_t decide() {
  if (!timed) return command;   // held mode: the last held command (0 from the HELLO on)
  // Timed mode: only the command computed for this interval may act over it; without one,
  // zero does no work, where holding the previous force could.
  Pending &slot = pending[sample_seq % TIMED_WINDOW];
  if (slot.valid && slot.apply_at == sample_seq) {
    slot.valid = false;
    return slot.value;
  }
  missed = enabled && !tripped;   // unanswered: reported in the SAMPLE that ends it
  return 0;
}

// Spec order: send SAMPLE j, decide [j, j+1], drive it until the next tick.
void tick(uint32_t now) {
  if (!tripped && now - last_cmd_us > (uint32_t)watchdog_ms * 1000) tripped = true;
  bool fault = digitalRead(PIN_FAULT) == LOW;
  uint8_t status = (enabled && !tripped && !fault ? ST_ENABLED : 0) |
                   (tripped ? ST_WATCHDOG : 0) | (fault ? ST_FAULT : 0) |
                   (rx_error ? ST_RX_ERROR : 0) | (missed ? ST_MISSED : 0) |
                   (late ? ST_LATE : 0);
  rx_error = missed = late = false;
  uint8_t s[15];
  put16(s, sample_seq);
  put32(s + 2, now);
  put32(s + 6, (uint32_t)encoder.read());
  put16(s + 10, (uint16_t)applied);   // held over the interval that ends now
  s[12] = status;
  put16(s + 13, last_cmd_seq);
  send_frame(SAMPLE, s, 15);
  int16_t due = decide();
  applied = (enabled && !tripped && !fault) ? due : 0;   // held until the next tick
  drive(applied);
  sample_seq++;
}

void setup() {
  pinMode(PIN_DIR, OUTPUT);
  pinMode(PIN_ENABLE, OUTPUT);
  pinMode(PIN_FAULT, INPUT_PULLUP);
  analogWriteResolution(PWM_BITS);
  drive(0);                       // motor off from power-up until a host enables it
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
