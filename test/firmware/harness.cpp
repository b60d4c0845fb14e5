// Runs the firmware sketch on a PC. Reads lines "MICROS HEX" from stdin: set the clock, feed
// the bytes (or "-" for none) to the serial port, call loop(). Writes what the device sent,
// as hex, to stdout.
#include <cstdio>
#include <iostream>
#include <string>

#include "Arduino.h"   // the Arduino IDE includes it before a sketch
#include "edcc_device.ino"

uint32_t g_micros = 0;
SerialPort Serial;

int main() {
  setup();
  std::string hex;
  unsigned long us;
  while (std::cin >> us >> hex) {
    g_micros = static_cast<uint32_t>(us);
    if (hex != "-")
      for (size_t i = 0; i + 1 < hex.size(); i += 2)
        Serial.in.push_back(static_cast<uint8_t>(std::stoi(hex.substr(i, 2), nullptr, 16)));
    loop();
  }
  for (uint8_t b : Serial.out) std::printf("%02x", b);
  std::printf("\n");
  return 0;
}
