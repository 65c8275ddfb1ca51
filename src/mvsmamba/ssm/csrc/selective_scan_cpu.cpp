// Fused CPU selective scan of mvsmamba.ssm.scan_backends (delta bias + softplus, the recurrence, D skip and the
// silu(z) gate), forward and backward.
//
// Plain C ABI on raw pointers, loaded with ctypes: no torch headers, so it compiles in about a second.
// Layouts (all contiguous): u, delta, z, out and their gradients (batch, dim, L); A (dim, N); D, delta_bias (dim);
// B, C and their gradients (batch, G, L, N), time-major per group so the N states of one step are adjacent (the
// channels-in-lanes forward reads B and C as given, (batch, G, N, L));
// last (batch, dim, N); checkpoints (batch, dim, n_chunks, N) = the state entering each chunk of `chunk` steps;
// grad_A (batch, dim, N), grad_D and grad_delta_bias (batch, dim): per batch, summed by the caller.
// Every channel is scanned step by step with its N states in registers, so no (batch, dim, L, N) tensor exists.
// Per chunk, the element-wise parts (softplus, gate, their derivatives) run as separate loops over time so that
// they vectorise; only the state loop is sequential.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "common.h"

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define MVSMAMBA_AVX2 1
#endif

namespace {

using mvsmamba::fast_exp;
using mvsmamba::parallel_for;
using mvsmamba::sigmoid;

constexpr int64_t kMaxState = 256;
constexpr int64_t kMaxChunk = 256;
// y of at least this many bytes is written around the caches (forward_lanes): about where streaming starts to pay
constexpr int64_t kStreamingBytes = int64_t(24) << 20;

// log1p(e) for e in [0, 1]: 2 atanh(s) with s = e / (2 + e) <= 1/3, odd series to s^13 (relative error < 1e-8).
inline float log1p_unit(float e) {
  const float s = e / (2.0f + e), s2 = s * s;
  float p = 1.0f / 13.0f;
  p = p * s2 + 1.0f / 11.0f;
  p = p * s2 + 1.0f / 9.0f;
  p = p * s2 + 1.0f / 7.0f;
  p = p * s2 + 1.0f / 5.0f;
  p = p * s2 + 1.0f / 3.0f;
  p = p * s2 + 1.0f;
  return 2.0f * s * p;
}

inline double log1p_unit(double e) { return std::log1p(e); }

// torch.nn.functional.softplus with beta 1, threshold 20
template <typename T>
inline T softplus(T x) {
  const T positive = x > T(0) ? x : T(0);
  const T soft = positive + log1p_unit(fast_exp(x > T(0) ? -x : x));
  return x > T(20) ? x : soft;
}

struct Problem {
  int64_t batch, dim, length, n_state, groups, chunk;
  bool softplus;
  int64_t n_chunks() const { return (length + chunk - 1) / chunk; }
};

// dt = softplus(delta + bias) (or without softplus) and drive = dt * u for `steps` steps.
template <typename T>
void step_sizes(const T* delta, const T* u, T bias, bool use_softplus, int64_t steps, T* raw, T* dt, T* drive) {
#pragma omp simd
  for (int64_t j = 0; j < steps; ++j) {
    raw[j] = delta[j] + bias;
    dt[j] = use_softplus ? softplus(raw[j]) : raw[j];
    drive[j] = dt[j] * u[j];
  }
}

// The sequential part of the forward: h <- exp(dt A) h + drive B, ys[j] = C . h, for `steps` steps.
template <typename T, int NS>
void state_loop(T* h, const T* A, const T* B, const T* C, const T* dt, const T* drive, int64_t steps,
                int64_t n_state_runtime, T* ys) {
  const int64_t n_state = NS ? NS : n_state_runtime;
  for (int64_t j = 0; j < steps; ++j) {
    const T* b_t = B + j * n_state;
    const T* c_t = C + j * n_state;
    const T step = dt[j], in = drive[j];
    T acc = 0;
#pragma omp simd reduction(+ : acc)
    for (int64_t n = 0; n < n_state; ++n) {
      h[n] = fast_exp(step * A[n]) * h[n] + in * b_t[n];
      acc += h[n] * c_t[n];
    }
    ys[j] = acc;
  }
}

#ifdef MVSMAMBA_AVX2
inline __m256 exp_avx2(__m256 x) {
  x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.0f)), _mm256_set1_ps(88.0f));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 p = _mm256_set1_ps(1.9875691500e-4f);
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.3981999507e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(8.3334519073e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(4.1665795894e-2f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.6666665459e-1f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(5.0000001201e-1f));
  p = _mm256_fmadd_ps(_mm256_mul_ps(p, r), r, _mm256_add_ps(r, _mm256_set1_ps(1.0f)));
  const __m256i bits = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(p, _mm256_castsi256_ps(bits));
}

#ifdef __AVX512F__
inline __m512 exp_avx512(__m512 x) {
  x = _mm512_min_ps(_mm512_max_ps(x, _mm512_set1_ps(-87.0f)), _mm512_set1_ps(88.0f));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693359375f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.12194440e-4f), r);
  __m512 p = _mm512_set1_ps(1.9875691500e-4f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.3981999507e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(8.3334519073e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(4.1665795894e-2f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.6666665459e-1f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(5.0000001201e-1f));
  p = _mm512_fmadd_ps(_mm512_mul_ps(p, r), r, _mm512_add_ps(r, _mm512_set1_ps(1.0f)));
  const __m512i bits = _mm512_slli_epi32(_mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127)), 23);
  return _mm512_mul_ps(p, _mm512_castsi512_ps(bits));
}
#endif

// 16 states in one AVX-512 register (or two AVX2 ones); the read-out C . h of 8 steps is summed across lanes
// together (one transpose-add) instead of step by step, which keeps horizontal additions off the loop.
template <>
void state_loop<float, 16>(float* h, const float* A, const float* B, const float* C, const float* dt,
                           const float* drive, int64_t steps, int64_t, float* ys) {
#ifdef __AVX512F__
  __m512 state = _mm512_loadu_ps(h);
  const __m512 a = _mm512_loadu_ps(A);
#else
  __m256 h0 = _mm256_loadu_ps(h), h1 = _mm256_loadu_ps(h + 8);
  const __m256 a0 = _mm256_loadu_ps(A), a1 = _mm256_loadu_ps(A + 8);
#endif
  __m256 products[8];
  int64_t j = 0;
  for (; j < steps; ++j) {
    const float* b_t = B + j * 16;
    const float* c_t = C + j * 16;
#ifdef __AVX512F__
    const __m512 step = _mm512_set1_ps(dt[j]), in = _mm512_set1_ps(drive[j]);
    state = _mm512_fmadd_ps(exp_avx512(_mm512_mul_ps(step, a)), state, _mm512_mul_ps(in, _mm512_loadu_ps(b_t)));
    const __m512 product = _mm512_mul_ps(state, _mm512_loadu_ps(c_t));
    products[j & 7] = _mm256_add_ps(_mm512_castps512_ps256(product), _mm512_extractf32x8_ps(product, 1));
#else
    const __m256 step = _mm256_set1_ps(dt[j]), in = _mm256_set1_ps(drive[j]);
    h0 = _mm256_fmadd_ps(exp_avx2(_mm256_mul_ps(step, a0)), h0, _mm256_mul_ps(in, _mm256_loadu_ps(b_t)));
    h1 = _mm256_fmadd_ps(exp_avx2(_mm256_mul_ps(step, a1)), h1, _mm256_mul_ps(in, _mm256_loadu_ps(b_t + 8)));
    products[j & 7] = _mm256_fmadd_ps(h1, _mm256_loadu_ps(c_t + 8), _mm256_mul_ps(h0, _mm256_loadu_ps(c_t)));
#endif
    if ((j & 7) == 7) {
      const __m256 s01 = _mm256_hadd_ps(products[0], products[1]), s23 = _mm256_hadd_ps(products[2], products[3]);
      const __m256 s45 = _mm256_hadd_ps(products[4], products[5]), s67 = _mm256_hadd_ps(products[6], products[7]);
      const __m256 s0123 = _mm256_hadd_ps(s01, s23), s4567 = _mm256_hadd_ps(s45, s67);
      _mm256_storeu_ps(ys + j - 7, _mm256_add_ps(_mm256_permute2f128_ps(s0123, s4567, 0x20),
                                                 _mm256_permute2f128_ps(s0123, s4567, 0x31)));
    }
  }
  for (int64_t k = steps & ~int64_t(7); k < steps; ++k) {  // the last, partial group of 8
    alignas(32) float lanes[8];
    _mm256_store_ps(lanes, products[k & 7]);
    float acc = 0;
    for (float lane : lanes) acc += lane;
    ys[k] = acc;
  }
#ifdef __AVX512F__
  _mm512_storeu_ps(h, state);
#else
  _mm256_storeu_ps(h, h0);
  _mm256_storeu_ps(h + 8, h1);
#endif
}
#endif

// ---- float forward with channels in the vector lanes ------------------------------------------------------------
// The per-channel loop above spends most of its time on one horizontal read-out sum per step. Here W channels of one
// group share a register: lane l holds channel d0 + l, and state n of all W channels is register h[n]. B_t[n] and
// C_t[n] are the same for every lane (one group), so they are broadcasts, read straight from the (batch, G, N, L)
// layout (no transposed copy; copying each chunk's rows into a small buffer, so that rows L apart could not share an L1
// set, was slower). The read-out C . h is a vertical FMA chain; exp is a table-based exp2 of eight
// instructions; softplus and the D skip are computed in the same (time, lane) layout. Each chunk's rows of delta and u
// are brought into it with W x W in-register transposes; y goes back the same way and is gated by silu(z) on z's own
// rows, so z is never transposed. Per state and step: the exp, h = dA h + (dt u) B, y += C h, 11 vector instructions;
// the machine's vector ports bound the call, not memory (docs/kernels.md).
#if defined(__AVX512F__) || defined(MVSMAMBA_AVX2)
constexpr float kLog2e = 1.44269504088896341f;

#ifdef __AVX512F__
struct Lanes {
  static constexpr int W = 16;
  using V = __m512;
  static V zero() { return _mm512_setzero_ps(); }
  static V set(float x) { return _mm512_set1_ps(x); }
  static V load(const float* p) { return _mm512_load_ps(p); }
  static V loadu(const float* p) { return _mm512_loadu_ps(p); }
  static void store(float* p, V v) { _mm512_store_ps(p, v); }
  static void storeu(float* p, V v) { _mm512_storeu_ps(p, v); }
  static void stream(float* p, V v) { _mm512_stream_ps(p, v); }  // p 64-byte aligned
  static V broadcast(const float* p) { return _mm512_set1_ps(*p); }
  static V mul(V a, V b) { return _mm512_mul_ps(a, b); }
  static V add(V a, V b) { return _mm512_add_ps(a, b); }
  static V fma(V a, V b, V c) { return _mm512_fmadd_ps(a, b, c); }
  static V max(V a, V b) { return _mm512_max_ps(a, b); }
  static V min(V a, V b) { return _mm512_min_ps(a, b); }
#ifdef __AVX512DQ__
  // -min(|x|, limit) and sign(x) min(|x|, limit), each one vrangeps (the smaller magnitude, its sign set or kept)
  static V clamp_negative_abs(V x, float limit) { return _mm512_range_ps(x, _mm512_set1_ps(limit), 0x0E); }
  static V clamp_abs(V x, float limit) { return _mm512_range_ps(x, _mm512_set1_ps(limit), 0x02); }
#else
  static V clamp_negative_abs(V x, float limit) {
    return _mm512_max_ps(_mm512_or_ps(x, _mm512_set1_ps(-0.0f)), _mm512_set1_ps(-limit));
  }
  static V clamp_abs(V x, float limit) {
    return _mm512_min_ps(_mm512_max_ps(x, _mm512_set1_ps(-limit)), _mm512_set1_ps(limit));
  }
#endif
  // 1 / x: the 14-bit estimate and one Newton step (relative error about 2^-27)
  static V reciprocal(V x) {
    const V r = _mm512_rcp14_ps(x);
    return _mm512_mul_ps(r, _mm512_fnmadd_ps(x, r, _mm512_set1_ps(2.0f)));
  }

  // 2^(x a2) = 2^floor(n) * 2^(k/32) * 2^f with n = round(32 x a2) / 32 = floor(n) + k/32 and |f| <= 1/64: one
  // table lookup of 2^(k/32) (a two-register permute) times 1 + f (c1 + c2 f), the degree-2 minimax polynomial for
  // 2^f - 1 (relative error 5e-8). scalef gives 0 and inf beyond the float range.
  struct Exp2 {
    V low, high;
    Exp2() {
      alignas(64) float table[32];
      for (int k = 0; k < 32; ++k) table[k] = static_cast<float>(std::exp2(k / 32.0));
      low = _mm512_load_ps(table), high = _mm512_load_ps(table + 16);
    }
    V operator()(V x, V a2) const {
      const V magic = _mm512_set1_ps(393216.0f);  // 1.5 * 2^18, where the spacing of floats is 1/32
      const V shifted = _mm512_fmadd_ps(x, a2, magic);
      const V n = _mm512_sub_ps(shifted, magic);
      const V f = _mm512_fmsub_ps(x, a2, n);
      const V power = _mm512_permutex2var_ps(low, _mm512_castps_si512(shifted), high);  // low 5 bits are k
      const V q = _mm512_fmadd_ps(f, _mm512_set1_ps(0.24022690951824188f), _mm512_set1_ps(0.6931573152542114f));
      return _mm512_scalef_ps(_mm512_fmadd_ps(_mm512_mul_ps(power, f), q, power), n);
    }
  };

  // log1p(e) for e in [0, 1]: 1 + e = (1 + E_k)(1 + r) with E_k = k / 31 the nearest of 32 points (k = round(31 e))
  // and r = (e - E_k) / (1 + E_k), |r| <= 1/62, so log1p(e) = log1p(E_k) + log1p(r), the first from a table and the
  // second by its series to r^4 (relative error 1.4e-8). e - E_k is exact (the two are within a factor 2, or E_k is
  // 0), so small e keep their relative accuracy. Three two-register lookups, one multiply and five FMAs.
  struct Log1pUnit {
    V point_low, point_high, inverse_low, inverse_high, log_low, log_high;
    Log1pUnit() {
      alignas(64) float point[32], inverse[32], log[32];
      for (int k = 0; k < 32; ++k) {
        point[k] = static_cast<float>(k / 31.0);
        inverse[k] = static_cast<float>(1.0 / (1.0 + static_cast<double>(point[k])));
        log[k] = static_cast<float>(std::log1p(static_cast<double>(point[k])));
      }
      point_low = _mm512_load_ps(point), point_high = _mm512_load_ps(point + 16);
      inverse_low = _mm512_load_ps(inverse), inverse_high = _mm512_load_ps(inverse + 16);
      log_low = _mm512_load_ps(log), log_high = _mm512_load_ps(log + 16);
    }
    V operator()(V e) const {
      // 1.5 * 2^23, where the spacing of floats is 1: the low 5 bits of the sum are k
      const __m512i k = _mm512_castps_si512(_mm512_fmadd_ps(e, _mm512_set1_ps(31.0f), _mm512_set1_ps(12582912.0f)));
      const V r = _mm512_mul_ps(_mm512_sub_ps(e, _mm512_permutex2var_ps(point_low, k, point_high)),
                                _mm512_permutex2var_ps(inverse_low, k, inverse_high));
      V q = _mm512_fmadd_ps(_mm512_set1_ps(-0.25f), r, _mm512_set1_ps(1.0f / 3.0f));
      q = _mm512_fmadd_ps(q, r, _mm512_set1_ps(-0.5f));
      q = _mm512_fmadd_ps(q, r, _mm512_set1_ps(1.0f));
      return _mm512_fmadd_ps(q, r, _mm512_permutex2var_ps(log_low, k, log_high));
    }
  };

  // rows[0..15] -> their transpose, in place (unpack within 128-bit blocks, then move the blocks)
  static void transpose(V* r) {
    V u[16];
    for (int i = 0; i < 16; i += 4) {
      const V t0 = _mm512_unpacklo_ps(r[i], r[i + 1]), t1 = _mm512_unpackhi_ps(r[i], r[i + 1]);
      const V t2 = _mm512_unpacklo_ps(r[i + 2], r[i + 3]), t3 = _mm512_unpackhi_ps(r[i + 2], r[i + 3]);
      u[i] = _mm512_shuffle_ps(t0, t2, 0x44), u[i + 1] = _mm512_shuffle_ps(t0, t2, 0xEE);
      u[i + 2] = _mm512_shuffle_ps(t1, t3, 0x44), u[i + 3] = _mm512_shuffle_ps(t1, t3, 0xEE);
    }
    for (int k = 0; k < 4; ++k) {  // u[i + k] holds columns k, k + 4, k + 8, k + 12 of rows i..i+3
      const V v = _mm512_shuffle_f32x4(u[k], u[4 + k], 0x88), w = _mm512_shuffle_f32x4(u[k], u[4 + k], 0xDD);
      const V v2 = _mm512_shuffle_f32x4(u[8 + k], u[12 + k], 0x88), w2 = _mm512_shuffle_f32x4(u[8 + k], u[12 + k], 0xDD);
      r[k] = _mm512_shuffle_f32x4(v, v2, 0x88), r[k + 8] = _mm512_shuffle_f32x4(v, v2, 0xDD);
      r[k + 4] = _mm512_shuffle_f32x4(w, w2, 0x88), r[k + 12] = _mm512_shuffle_f32x4(w, w2, 0xDD);
    }
  }
};
#else
struct Lanes {
  static constexpr int W = 8;
  using V = __m256;
  static V zero() { return _mm256_setzero_ps(); }
  static V set(float x) { return _mm256_set1_ps(x); }
  static V load(const float* p) { return _mm256_load_ps(p); }
  static V loadu(const float* p) { return _mm256_loadu_ps(p); }
  static void store(float* p, V v) { _mm256_store_ps(p, v); }
  static void storeu(float* p, V v) { _mm256_storeu_ps(p, v); }
  static void stream(float* p, V v) { _mm256_stream_ps(p, v); }  // p 32-byte aligned
  static V broadcast(const float* p) { return _mm256_broadcast_ss(p); }
  static V mul(V a, V b) { return _mm256_mul_ps(a, b); }
  static V add(V a, V b) { return _mm256_add_ps(a, b); }
  static V fma(V a, V b, V c) { return _mm256_fmadd_ps(a, b, c); }
  static V max(V a, V b) { return _mm256_max_ps(a, b); }
  static V min(V a, V b) { return _mm256_min_ps(a, b); }
  static V clamp_negative_abs(V x, float limit) {  // -min(|x|, limit)
    return _mm256_max_ps(_mm256_or_ps(x, _mm256_set1_ps(-0.0f)), _mm256_set1_ps(-limit));
  }
  static V clamp_abs(V x, float limit) {  // sign(x) min(|x|, limit)
    return _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-limit)), _mm256_set1_ps(limit));
  }
  static V reciprocal(V x) {  // 12-bit estimate and one Newton step (relative error about 2^-23)
    const V r = _mm256_rcp_ps(x);
    return _mm256_mul_ps(r, _mm256_fnmadd_ps(x, r, _mm256_set1_ps(2.0f)));
  }

  // as the AVX-512 one with a table of 2^(k/8), a degree-3 polynomial on |f| <= 1/16 (relative error 3e-8) and
  // the power of two added to the exponent bits; arguments are clamped to [-127, 127] (so 2^127 stands for inf)
  // and results below 2^-125 are 0
  struct Exp2 {
    V table;
    Exp2() {
      alignas(32) float values[8];
      for (int k = 0; k < 8; ++k) values[k] = static_cast<float>(std::exp2(k / 8.0));
      table = _mm256_load_ps(values);
    }
    V operator()(V x, V a2) const {
      const V y = _mm256_min_ps(_mm256_max_ps(_mm256_mul_ps(x, a2), _mm256_set1_ps(-127.0f)), _mm256_set1_ps(127.0f));
      const V magic = _mm256_set1_ps(1572864.0f);  // 1.5 * 2^20, where the spacing of floats is 1/8
      const V shifted = _mm256_add_ps(y, magic);
      const V n = _mm256_sub_ps(shifted, magic);
      const V f = _mm256_sub_ps(y, n);
      const __m256i eighths = _mm256_sub_epi32(_mm256_castps_si256(shifted), _mm256_castps_si256(magic));
      const V fraction = _mm256_permutevar8x32_ps(table, eighths);  // low 3 bits = k
      V p = _mm256_fmadd_ps(_mm256_set1_ps(0.0554962232708931f), f, _mm256_set1_ps(0.2402576357126236f));
      p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(0.6931472420692444f));
      p = _mm256_mul_ps(p, f);
      const V mantissa = _mm256_fmadd_ps(p, fraction, fraction);
      const __m256i power = _mm256_slli_epi32(_mm256_srai_epi32(eighths, 3), 23);
      const V value = _mm256_castsi256_ps(_mm256_add_epi32(_mm256_castps_si256(mantissa), power));
      return _mm256_and_ps(value, _mm256_cmp_ps(n, _mm256_set1_ps(-125.0f), _CMP_GE_OQ));
    }
  };

  // log1p(e) for e in [0, 1] as 2 atanh(s), s = e / (2 + e) <= 1/3, by the odd series to s^13 (relative error
  // below 1e-8); an 8-entry table would leave |r| up to 1/16 and need as many terms
  struct Log1pUnit {
    V operator()(V e) const {
      const V s = _mm256_mul_ps(e, reciprocal(_mm256_add_ps(e, _mm256_set1_ps(2.0f)))), s2 = _mm256_mul_ps(s, s);
      V p = _mm256_fmadd_ps(_mm256_set1_ps(1.0f / 13.0f), s2, _mm256_set1_ps(1.0f / 11.0f));
      for (const float c : {1.0f / 9.0f, 1.0f / 7.0f, 1.0f / 5.0f, 1.0f / 3.0f, 1.0f})
        p = _mm256_fmadd_ps(p, s2, _mm256_set1_ps(c));
      return _mm256_mul_ps(_mm256_add_ps(s, s), p);
    }
  };

  static void transpose(V* r) {
    const V t0 = _mm256_unpacklo_ps(r[0], r[1]), t1 = _mm256_unpackhi_ps(r[0], r[1]);
    const V t2 = _mm256_unpacklo_ps(r[2], r[3]), t3 = _mm256_unpackhi_ps(r[2], r[3]);
    const V t4 = _mm256_unpacklo_ps(r[4], r[5]), t5 = _mm256_unpackhi_ps(r[4], r[5]);
    const V t6 = _mm256_unpacklo_ps(r[6], r[7]), t7 = _mm256_unpackhi_ps(r[6], r[7]);
    const V u0 = _mm256_shuffle_ps(t0, t2, 0x44), u1 = _mm256_shuffle_ps(t0, t2, 0xEE);
    const V u2 = _mm256_shuffle_ps(t1, t3, 0x44), u3 = _mm256_shuffle_ps(t1, t3, 0xEE);
    const V u4 = _mm256_shuffle_ps(t4, t6, 0x44), u5 = _mm256_shuffle_ps(t4, t6, 0xEE);
    const V u6 = _mm256_shuffle_ps(t5, t7, 0x44), u7 = _mm256_shuffle_ps(t5, t7, 0xEE);
    r[0] = _mm256_permute2f128_ps(u0, u4, 0x20), r[1] = _mm256_permute2f128_ps(u1, u5, 0x20);
    r[2] = _mm256_permute2f128_ps(u2, u6, 0x20), r[3] = _mm256_permute2f128_ps(u3, u7, 0x20);
    r[4] = _mm256_permute2f128_ps(u0, u4, 0x31), r[5] = _mm256_permute2f128_ps(u1, u5, 0x31);
    r[6] = _mm256_permute2f128_ps(u2, u6, 0x31), r[7] = _mm256_permute2f128_ps(u3, u7, 0x31);
  }
};
#endif

// Applies when every block of W channels lies in one group.
inline bool lanes_apply(const Problem& p) { return p.dim % Lanes::W == 0 && (p.dim / p.groups) % Lanes::W == 0; }

// rows[l * stride + j] (W rows, `steps` columns) -> lanes[j * pitch + l], W x W tiles at a time
inline void rows_to_lanes(const float* rows, int64_t stride, int64_t steps, float* lanes, int64_t pitch) {
  constexpr int W = Lanes::W;
  int64_t j = 0;
  for (; j + W <= steps; j += W) {
    Lanes::V tile[W];
    for (int l = 0; l < W; ++l) tile[l] = Lanes::loadu(rows + l * stride + j);
    Lanes::transpose(tile);
    for (int k = 0; k < W; ++k) Lanes::store(lanes + (j + k) * pitch, tile[k]);
  }
  for (; j < steps; ++j)
    for (int l = 0; l < W; ++l) lanes[j * pitch + l] = rows[l * stride + j];
}

// softplus() above, W lanes at a time: max(x, 0) + log1p(e), e = exp(-|x|) in (0, 1]. torch's threshold (x itself
// above 20) needs no branch: there log1p(e) < 2.1e-9 is below half an ulp of x, so the sum rounds to x. |x| is
// clamped to 100 inside the exp, where e is 0 in float, which keeps the exp's range reduction valid for any x.
inline Lanes::V softplus_lanes(Lanes::V x, const Lanes::Exp2& exp2, const Lanes::Log1pUnit& log1p_unit) {
  using L = Lanes;
  const L::V e = exp2(L::clamp_negative_abs(x, 100.0f), L::set(kLog2e));
  return L::add(L::max(x, L::zero()), log1p_unit(e));
}

// z * sigmoid(z), with z clamped to [-88, 88] inside the exp so that it stays finite
inline Lanes::V silu_lanes(Lanes::V z, const Lanes::Exp2& exp2) {
  using L = Lanes;
  const L::V clamped = L::clamp_abs(z, 88.0f);
  return L::mul(z, L::reciprocal(L::add(L::set(1.0f), exp2(clamped, L::set(-kLog2e)))));
}

// the inverse of rows_to_lanes, lanes[j * pitch + l] -> rows[l * stride + j], times silu(z[l * stride + j]) where z
// is given: the gate is computed on z's own rows, so z is never transposed. `streaming`: whole tiles go out with
// non-temporal stores (rows and stride aligned to whole vectors).
inline void lanes_to_rows(const float* lanes, int64_t pitch, int64_t steps, float* rows, int64_t stride,
                          const float* z, const Lanes::Exp2& exp2, bool streaming) {
  using L = Lanes;
  constexpr int W = L::W;
  int64_t j = 0;
  for (; j + W <= steps; j += W) {
    L::V tile[W];
    for (int k = 0; k < W; ++k) tile[k] = L::load(lanes + (j + k) * pitch);
    L::transpose(tile);
    for (int l = 0; l < W; ++l) {
      const L::V y = z ? L::mul(tile[l], silu_lanes(L::loadu(z + l * stride + j), exp2)) : tile[l];
      if (streaming) L::stream(rows + l * stride + j, y);
      else L::storeu(rows + l * stride + j, y);
    }
  }
  for (; j < steps; ++j) {  // the last steps one at a time, with the same vector gate
    alignas(64) float gate[W];
    for (int l = 0; l < W; ++l) gate[l] = z ? z[l * stride + j] : 0.0f;
    if (z) L::store(gate, silu_lanes(L::load(gate), exp2));
    for (int l = 0; l < W; ++l) rows[l * stride + j] = z ? lanes[j * pitch + l] * gate[l] : lanes[j * pitch + l];
  }
}

// Keeps the thread's denormals-are-zero and flush-to-zero modes on while it lives: a decay far below the float
// range would otherwise make every later multiplication with that state take a microcode assist.
class FlushDenormals {
 public:
  FlushDenormals() : saved_(_mm_getcsr()) { _mm_setcsr(saved_ | 0x8040); }
  ~FlushDenormals() { _mm_setcsr(saved_); }

 private:
  unsigned saved_;
};

template <int NS>
void forward_lanes(const float* u, const float* delta, const float* A, const float* B, const float* C,
                   const float* D, const float* z, const float* delta_bias, float* out, float* last,
                   float* checkpoints, const Problem& p, int threads) {
  using L = Lanes;
  using V = L::V;
  constexpr int W = L::W;
  const int64_t length = p.length, per_group = p.dim / p.groups, n_chunks = p.n_chunks(), blocks = p.dim / W;
  const L::Exp2 exp2;
  const L::Log1pUnit log1p_unit;
  // An output larger than the caches goes to memory anyway: written with non-temporal stores it skips the read for
  // ownership of every line of y, a fifth of the call's traffic. Below that y stays in cache for its reader.
  const bool streaming = reinterpret_cast<uintptr_t>(out) % 64 == 0 && length % W == 0 && p.chunk % W == 0 &&
                         p.batch * p.dim * length * static_cast<int64_t>(sizeof(float)) >= kStreamingBytes;
  parallel_for(p.batch * blocks, threads, [&](int64_t task) {
    const FlushDenormals flush;
    const int64_t b = task / blocks, d0 = (task % blocks) * W, g = d0 / per_group;
    const float* B_g = B + (b * p.groups + g) * length * NS;
    const float* C_g = C + (b * p.groups + g) * length * NS;
    const int64_t first = b * p.dim + d0;  // the block's first channel
    alignas(64) float a2[NS][W], state[NS][W], lane_bias[W], lane_skip[W];
    alignas(64) float delta_t[kMaxChunk][W], u_t[kMaxChunk][W], y_t[kMaxChunk][W];
    alignas(64) float in_t[kMaxChunk][W];
    for (int l = 0; l < W; ++l) {
      for (int n = 0; n < NS; ++n) a2[n][l] = A[(d0 + l) * NS + n] * kLog2e;
      lane_bias[l] = delta_bias ? delta_bias[d0 + l] : 0.0f;
      lane_skip[l] = D ? D[d0 + l] : 0.0f;
    }
    const V bias = L::load(lane_bias), skip = L::load(lane_skip);
    V h[NS];
#pragma GCC unroll 16
    for (int n = 0; n < NS; ++n) h[n] = L::zero();
    auto copy_state = [&](float* target, int64_t stride) {  // h -> target[lane * stride + n]
#pragma GCC unroll 16
      for (int n = 0; n < NS; ++n) L::store(state[n], h[n]);
      for (int l = 0; l < W; ++l)
        for (int n = 0; n < NS; ++n) target[l * stride + n] = state[n][l];
    };
    for (int64_t c = 0; c < n_chunks; ++c) {
      const int64_t t0 = c * p.chunk, steps = std::min(p.chunk, length - t0), rows = first * length + t0;
      if (checkpoints) copy_state(checkpoints + (first * n_chunks + c) * NS, n_chunks * NS);
      rows_to_lanes(delta + rows, length, steps, delta_t[0], W);
      rows_to_lanes(u + rows, length, steps, u_t[0], W);
      // While this chunk is scanned, the next one's rows of delta, u and z are fetched into L2 and, unless y is
      // streamed, its rows of y are claimed for writing, a few lines a step (without the latter, lanes_to_rows waits
      // on each line's read for ownership). B and C are reused by all the blocks of a group
      // (below).
      const int64_t next = t0 + p.chunk, next_steps = std::min(p.chunk, length - next);
      const int64_t lines = next_steps > 0 ? (next_steps + 15) / 16 : 0;
      // The step sizes and the scan's input come first, for the whole chunk: they do not depend on the state, and
      // inside the recurrence their long softplus chain would sit before each step's exps. The gate is applied as y
      // goes back to rows.
      for (int64_t j = 0; j < steps; ++j) {
        const V raw = L::add(L::load(delta_t[j]), bias);
        const V step = p.softplus ? softplus_lanes(raw, exp2, log1p_unit) : raw;
        L::store(delta_t[j], step);
        L::store(in_t[j], L::mul(step, L::load(u_t[j])));
      }
      // the addresses first, then spread over the steps Bresenham-style (no division in the step loop)
      const float* lines_ahead[(4 * W + 2 * NS) * (kMaxChunk + 15) / 16];
      int64_t planned = 0;
      for (const float* source : {delta, u, z})
        if (source)
          for (int l = 0; l < W; ++l)
            for (int64_t line = 0; line < lines; ++line)
              lines_ahead[planned++] = source + (first + l) * length + next + line * 16;
      // A group's B and C rows come from memory for the blocks that start on it together, about one per thread
      // (tasks are handed out in order); the later blocks find them in cache, so only the first ones prefetch them.
      if ((d0 % per_group) / W < threads)
        for (const float* source : {B_g, C_g})
          for (int n = 0; n < NS; ++n)
            for (int64_t line = 0; line < lines; ++line)
              lines_ahead[planned++] = source + n * length + next + line * 16;
      const int64_t reads = planned;
      if (!streaming)
        for (int l = 0; l < W; ++l)
          for (int64_t line = 0; line < lines; ++line)
            lines_ahead[planned++] = out + (first + l) * length + next + line * 16;
      int64_t issued = 0, credit = 0;
      for (int64_t j = 0; j < steps; ++j) {
        for (credit += planned; credit >= steps && issued < planned; credit -= steps, ++issued)
          if (issued < reads) __builtin_prefetch(lines_ahead[issued], 0, 2);
          else __builtin_prefetch(lines_ahead[issued], 1, 2);
        const V step = L::load(delta_t[j]), in = L::load(in_t[j]);
        const float* b_t = B_g + t0 + j;  // state n of step t at [n * length + t]
        const float* c_t = C_g + t0 + j;
        V y_even = L::zero(), y_odd = L::zero();  // two read-out chains, half as long
#pragma GCC unroll 16
        for (int n = 0; n < NS; ++n) {
          h[n] = L::fma(exp2(step, L::load(a2[n])), h[n], L::mul(in, L::broadcast(b_t + n * length)));
          if (n % 2 == 0) y_even = L::fma(h[n], L::broadcast(c_t + n * length), y_even);
          else y_odd = L::fma(h[n], L::broadcast(c_t + n * length), y_odd);
        }
        const V y = L::fma(skip, L::load(u_t[j]), L::add(y_even, y_odd));
        L::store(y_t[j], y);
      }
      lanes_to_rows(y_t[0], W, steps, out + rows, length, z ? z + rows : nullptr, exp2, streaming);
    }
    if (last) copy_state(last + first * NS, NS);
    if (streaming) _mm_sfence();  // the task's streamed lines are visible before its thread moves on
  });
}
#endif

template <typename T, int NS>
void forward(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, const T* z,
             const T* delta_bias, T* out, T* last, T* checkpoints, const Problem& p, int threads) {
  const int64_t n_state = p.n_state, length = p.length, per_group = p.dim / p.groups, n_chunks = p.n_chunks();
  parallel_for(p.batch * p.dim, threads, [&](int64_t channel) {
    const int64_t b = channel / p.dim, d = channel % p.dim, g = d / per_group;
    const int64_t bc = (b * p.groups + g) * length * n_state;
    const T* u_c = u + channel * length;
    const T* delta_c = delta + channel * length;
    const T* z_c = z ? z + channel * length : nullptr;
    T* out_c = out + channel * length;
    const T bias = delta_bias ? delta_bias[d] : T(0), skip = D ? D[d] : T(0);
    alignas(64) T h[NS ? NS : kMaxState];
    alignas(64) T raw[kMaxChunk], dt[kMaxChunk], drive[kMaxChunk], ys[kMaxChunk];
    std::fill(h, h + n_state, T(0));
    for (int64_t c = 0; c < n_chunks; ++c) {
      const int64_t t0 = c * p.chunk, steps = std::min(p.chunk, length - t0);
      if (checkpoints) std::memcpy(checkpoints + (channel * n_chunks + c) * n_state, h, n_state * sizeof(T));
      step_sizes(delta_c + t0, u_c + t0, bias, p.softplus, steps, raw, dt, drive);
      state_loop<T, NS>(h, A + d * n_state, B + bc + t0 * n_state, C + bc + t0 * n_state, dt, drive, steps,
                        n_state, ys);
#pragma omp simd
      for (int64_t j = 0; j < steps; ++j) {
        const T y = ys[j] + skip * u_c[t0 + j];
        out_c[t0 + j] = z_c ? y * z_c[t0 + j] * sigmoid(z_c[t0 + j]) : y;
      }
    }
    if (last) std::memcpy(last + channel * n_state, h, n_state * sizeof(T));
  });
}

// Backward of one (batch, group) task: its channels one after another, each chunk rescanned from its checkpoint into
// a small buffer, then walked back with the adjoint lambda = dLoss/dh_t. grad_B and grad_C of the group accumulate
// over its channels (so tasks never share an output).
template <typename T, int NS>
void backward(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, const T* z,
              const T* delta_bias, const T* checkpoints, const T* grad_out, const T* grad_last, T* grad_u,
              T* grad_delta, T* grad_A, T* grad_B, T* grad_C, T* grad_D, T* grad_z, T* grad_delta_bias,
              const Problem& p, int threads) {
  const int64_t n_state = NS ? NS : p.n_state;
  const int64_t length = p.length, per_group = p.dim / p.groups, n_chunks = p.n_chunks(), chunk = p.chunk;
  parallel_for(p.batch * p.groups, threads, [&](int64_t task) {
    const int64_t b = task / p.groups, g = task % p.groups;
    const int64_t bc = task * length * n_state;
    T* gB = grad_B + bc;
    T* gC = grad_C + bc;
    std::fill(gB, gB + length * n_state, T(0));
    std::fill(gC, gC + length * n_state, T(0));
    // states[j] = h_{t0 + j - 1} (states[0] the chunk's checkpoint), decays[j] = exp(dt_{t0+j} A)
    std::vector<T> states((chunk + 1) * n_state), decays(chunk * n_state);
    std::vector<T> raw(chunk), dt(chunk), drive(chunk), ys(chunk), grad_drive(chunk), grad_exponent(chunk);
    alignas(64) T lam[NS ? NS : kMaxState];
    for (int64_t d = g * per_group; d < (g + 1) * per_group; ++d) {
      const int64_t channel = b * p.dim + d;
      const T* u_c = u + channel * length;
      const T* z_c = z ? z + channel * length : nullptr;
      const T* go = grad_out + channel * length;
      const T* A_d = A + d * n_state;
      const T bias = delta_bias ? delta_bias[d] : T(0), skip = D ? D[d] : T(0);
      T* gA = grad_A + channel * n_state;
      T grad_skip = 0, grad_bias = 0;
      for (int64_t n = 0; n < n_state; ++n) {
        lam[n] = grad_last ? grad_last[channel * n_state + n] : T(0);
        gA[n] = 0;
      }
      for (int64_t c = n_chunks - 1; c >= 0; --c) {
        const int64_t t0 = c * chunk, steps = std::min(chunk, length - t0);
        const T* B_c = B + bc + t0 * n_state;
        const T* C_c = C + bc + t0 * n_state;
        step_sizes(delta + channel * length + t0, u_c + t0, bias, p.softplus, steps, raw.data(), dt.data(),
                   drive.data());
        std::memcpy(states.data(), checkpoints + (channel * n_chunks + c) * n_state, n_state * sizeof(T));
        for (int64_t j = 0; j < steps; ++j) {
          const T step = dt[j], in = drive[j];
          const T* b_t = B_c + j * n_state;
          const T* h_prev = states.data() + j * n_state;
          T* h_next = states.data() + (j + 1) * n_state;
          T* decay = decays.data() + j * n_state;
#pragma omp simd
          for (int64_t n = 0; n < n_state; ++n) {
            decay[n] = fast_exp(step * A_d[n]);
            h_next[n] = decay[n] * h_prev[n] + in * b_t[n];
          }
        }
        // gradient into the gated sum y + D u, per step: grad_out * silu(z)
        alignas(64) T grad_y[kMaxChunk];
#pragma omp simd
        for (int64_t j = 0; j < steps; ++j) {
          const T zt = z_c ? z_c[t0 + j] : T(0);
          grad_y[j] = z_c ? go[t0 + j] * zt * sigmoid(zt) : go[t0 + j];
        }
        for (int64_t j = steps - 1; j >= 0; --j) {
          const T step = dt[j], in = drive[j], g_y = grad_y[j];
          const T* b_t = B_c + j * n_state;
          const T* c_t = C_c + j * n_state;
          T* gb_t = gB + (t0 + j) * n_state;
          T* gc_t = gC + (t0 + j) * n_state;
          const T* h_prev = states.data() + j * n_state;
          const T* h_t = states.data() + (j + 1) * n_state;
          const T* decay = decays.data() + j * n_state;
          T sum_drive = 0, sum_exponent = 0, y = 0;
#pragma omp simd reduction(+ : sum_drive, sum_exponent, y)
          for (int64_t n = 0; n < n_state; ++n) {
            const T l = lam[n] + g_y * c_t[n];
            y += c_t[n] * h_t[n];
            gc_t[n] += g_y * h_t[n];
            gb_t[n] += l * in;
            sum_drive += l * b_t[n];
            const T through_decay = l * decay[n] * h_prev[n];  // dLoss/d(dt_t A_n)
            sum_exponent += through_decay * A_d[n];
            gA[n] += through_decay * step;
            lam[n] = l * decay[n];
          }
          ys[j] = y;
          grad_drive[j] = sum_drive;
          grad_exponent[j] = sum_exponent;
        }
        T* gu = grad_u + channel * length + t0;
        T* gdelta = grad_delta + channel * length + t0;
        T* gz = grad_z ? grad_z + channel * length + t0 : nullptr;
#pragma omp simd reduction(+ : grad_skip, grad_bias)
        for (int64_t j = 0; j < steps; ++j) {
          const T ut = u_c[t0 + j];
          gu[j] = grad_drive[j] * dt[j] + grad_y[j] * skip;
          grad_skip += grad_y[j] * ut;
          const T grad_dt = grad_drive[j] * ut + grad_exponent[j];
          const T grad_raw = p.softplus ? grad_dt * sigmoid(raw[j]) : grad_dt;
          gdelta[j] = grad_raw;
          grad_bias += grad_raw;
          if (gz) {
            const T zt = z_c[t0 + j], s = sigmoid(zt);
            gz[j] = go[t0 + j] * (ys[j] + skip * ut) * s * (T(1) + zt * (T(1) - s));
          }
        }
      }
      if (grad_D) grad_D[channel] = grad_skip;
      if (grad_delta_bias) grad_delta_bias[channel] = grad_bias;
    }
  });
}

}  // namespace

extern "C" {

#define MVSMAMBA_DISPATCH_N(CALL) \
  if (problem.n_state == 16) {    \
    CALL(16);                     \
  } else {                        \
    CALL(0);                      \
  }

// Return 0, or 1 when the sizes exceed the kernel's stack buffers (the caller then uses another backend).
#define MVSMAMBA_DEFINE(SUFFIX, T)                                                                                   \
  int mvsmamba_scan_forward_##SUFFIX(const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D,     \
                                     const T* z, const T* delta_bias, T* out, T* last, T* checkpoints,               \
                                     int64_t batch, int64_t dim, int64_t length, int64_t n_state, int64_t groups,    \
                                     int64_t chunk, int softplus, int threads) {                                     \
    const Problem problem{batch, dim, length, n_state, groups, chunk, softplus != 0};                                \
    if (n_state > kMaxState || chunk > kMaxChunk) return 1;                                                          \
    MVSMAMBA_DISPATCH_N(MVSMAMBA_FORWARD_##SUFFIX)                                                                   \
    return 0;                                                                                                        \
  }                                                                                                                  \
  int mvsmamba_scan_backward_##SUFFIX(                                                                               \
      const T* u, const T* delta, const T* A, const T* B, const T* C, const T* D, const T* z, const T* delta_bias,  \
      const T* checkpoints, const T* grad_out, const T* grad_last, T* grad_u, T* grad_delta, T* grad_A, T* grad_B,   \
      T* grad_C, T* grad_D, T* grad_z, T* grad_delta_bias, int64_t batch, int64_t dim, int64_t length,              \
      int64_t n_state, int64_t groups, int64_t chunk, int softplus, int threads) {                                   \
    const Problem problem{batch, dim, length, n_state, groups, chunk, softplus != 0};                                \
    if (n_state > kMaxState || chunk > kMaxChunk) return 1;                                                          \
    MVSMAMBA_DISPATCH_N(MVSMAMBA_BACKWARD_##SUFFIX)                                                                  \
    return 0;                                                                                                        \
  }

#define MVSMAMBA_FORWARD_f32(NS) \
  forward<float, NS>(u, delta, A, B, C, D, z, delta_bias, out, last, checkpoints, problem, threads)
#define MVSMAMBA_FORWARD_f64(NS) \
  forward<double, NS>(u, delta, A, B, C, D, z, delta_bias, out, last, checkpoints, problem, threads)
#define MVSMAMBA_BACKWARD_f32(NS)                                                                                  \
  backward<float, NS>(u, delta, A, B, C, D, z, delta_bias, checkpoints, grad_out, grad_last, grad_u, grad_delta, \
                      grad_A, grad_B, grad_C, grad_D, grad_z, grad_delta_bias, problem, threads)
#define MVSMAMBA_BACKWARD_f64(NS)                                                                                   \
  backward<double, NS>(u, delta, A, B, C, D, z, delta_bias, checkpoints, grad_out, grad_last, grad_u, grad_delta, \
                       grad_A, grad_B, grad_C, grad_D, grad_z, grad_delta_bias, problem, threads)

MVSMAMBA_DEFINE(f32, float)
MVSMAMBA_DEFINE(f64, double)

// The forward with channels in the vector lanes, same arguments as mvsmamba_scan_forward_f32. Returns 0, or 1
// where it does not apply (N != 16, blocks of W channels crossing groups, a build without AVX2): the caller then
// uses mvsmamba_scan_forward_f32.
int mvsmamba_scan_forward_lanes_f32(const float* u, const float* delta, const float* A, const float* B,
                                    const float* C, const float* D, const float* z, const float* delta_bias,
                                    float* out, float* last, float* checkpoints, int64_t batch, int64_t dim,
                                    int64_t length, int64_t n_state, int64_t groups, int64_t chunk, int softplus,
                                    int threads) {
#if defined(__AVX512F__) || defined(MVSMAMBA_AVX2)
  const Problem problem{batch, dim, length, n_state, groups, chunk, softplus != 0};
  if (n_state != 16 || chunk > kMaxChunk || !lanes_apply(problem)) return 1;
  forward_lanes<16>(u, delta, A, B, C, D, z, delta_bias, out, last, checkpoints, problem, threads);
  return 0;
#else
  return 1;
#endif
}

// Channels per vector register of the lanes path this build compiled: 16 (AVX-512), 8 (AVX2 + FMA), 0 (none: every
// shape takes the per-channel loops). The tests choose their shapes and accuracy bounds by it.
int mvsmamba_lanes_width() {
#if defined(__AVX512F__)
  return 16;
#elif defined(MVSMAMBA_AVX2)
  return 8;
#else
  return 0;
#endif
}

}  // extern "C"
