// Just enough of the Arduino API for the firmware sketch to build and run on a PC (tests only).
#pragma once
#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <vector>

using std::min;
const int OUTPUT = 1, INPUT_PULLUP = 2, LOW = 0, HIGH = 1;
#define constrain(x, a, b) ((x) < (a) ? (a) : (x) > (b) ? (b) : (x))

extern uint32_t g_micros;
inline uint32_t micros() { return g_micros; }
inline void pinMode(int, int) {}
inline void digitalWrite(int, int) {}
inline int digitalRead(int) { return HIGH; }   // no amplifier fault
inline void analogWrite(int, uint32_t) {}
inline void analogWriteResolution(int) {}

// The USB serial port: bytes the host sent, bytes the device wrote.
struct SerialPort {
  std::vector<uint8_t> in, out;
  size_t pos = 0;
  explicit operator bool() const { return true; }
  int available() const { return static_cast<int>(in.size() - pos); }
  int read() { return pos < in.size() ? in[pos++] : -1; }
  size_t write(const uint8_t *p, size_t n) { out.insert(out.end(), p, p + n); return n; }
  void begin(long) {}
};
extern SerialPort Serial;
