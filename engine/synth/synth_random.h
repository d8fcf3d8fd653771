// Counter-based random numbers for the synthetic bundle: every random
// quantity is a pure function of (seed, stream, index), so the output does not
// depend on the thread count or on the order work is scheduled in.
#pragma once

#include <cmath>
#include <cstdint>

namespace limner::synth {

// Independent streams derived from one user seed.
enum class Stream : uint64_t {
  kScene = 1,
  kRig = 2,
  kCameras = 3,
  kCoarsePose = 4,
  kExposure = 5,
  kImageNoise = 6,
  kLidar = 7,
  kTexture = 8,
};

inline uint64_t SplitMix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

inline uint64_t HashKey(uint64_t a, uint64_t b) {
  return SplitMix64(a ^ SplitMix64(b + 0x632BE59BD9B4E019ull));
}
inline uint64_t HashKey(uint64_t a, uint64_t b, uint64_t c) { return HashKey(HashKey(a, b), c); }
inline uint64_t StreamKey(uint64_t seed, Stream stream) {
  return HashKey(seed, static_cast<uint64_t>(stream));
}

// [0, 1) from the top 53 bits.
inline double ToUnit(uint64_t h) { return static_cast<double>(h >> 11) * 0x1.0p-53; }

// Cheap approximately Gaussian value (Irwin-Hall of four 16-bit uniforms,
// unit variance, bounded at +-3.46): for image noise, where millions are drawn.
inline float FastGaussian(uint64_t h) {
  const float s = static_cast<float>(h & 0xFFFF) + static_cast<float>((h >> 16) & 0xFFFF) +
                  static_cast<float>((h >> 32) & 0xFFFF) + static_cast<float>(h >> 48);
  return (s * (1.0f / 65536.0f) - 2.0f) * 1.7320508f;
}

// Exact Gaussian (Box-Muller) from a key.
inline double HashGaussian(uint64_t key) {
  const double u1 = ToUnit(SplitMix64(key)) + 0x1.0p-54;
  const double u2 = ToUnit(SplitMix64(key ^ 0xD1B54A32D192ED03ull));
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

// Sequential generator for the few hundred draws of scene and rig layout.
class Rng {
 public:
  explicit Rng(uint64_t key) : state_(key) {}
  uint64_t Next() {
    state_ += 0x9E3779B97F4A7C15ull;
    return SplitMix64(state_);
  }
  double Uniform() { return ToUnit(Next()); }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  int UniformInt(int n) { return static_cast<int>(Uniform() * n) % n; }  // [0, n)
  bool Bernoulli(double p) { return Uniform() < p; }
  double Normal() { return HashGaussian(Next()); }

 private:
  uint64_t state_;
};

// 32-bit lattice hash for procedural textures: [0, 1).
inline float LatticeHash(int x, int y, int z, uint32_t seed) {
  uint32_t h = static_cast<uint32_t>(x) * 0x8DA6B343u ^ static_cast<uint32_t>(y) * 0xD8163841u ^
               static_cast<uint32_t>(z) * 0xCB1AB31Fu ^ seed * 0x9E3779B9u;
  h ^= h >> 16;
  h *= 0x7FEB352Du;
  h ^= h >> 15;
  h *= 0x846CA68Bu;
  h ^= h >> 16;
  return static_cast<float>(h >> 8) * (1.0f / 16777216.0f);
}

}  // namespace limner::synth
