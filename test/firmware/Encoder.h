// The quadrature encoder library, stubbed: the tests check timing, not counts.
#pragma once
#include <cstdint>
struct Encoder {
  Encoder(int, int) {}
  int32_t read() { return 0; }
};
