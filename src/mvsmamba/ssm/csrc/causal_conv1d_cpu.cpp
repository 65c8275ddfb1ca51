// Causal depth-wise convolution with an optional silu, forward and backward, of mvsmamba.ssm.conv_backends:
// out[t] = act(bias + sum_j weight[j] x[t - K + 1 + j]), zeros before the start (K = the kernel width).
//
// Layouts (contiguous): x, out and their gradients (batch, channels, L); weight (channels, K); bias (channels) or
// NULL; grad_weight (batch, channels, K) and grad_bias (batch, channels): per batch element, summed by the caller.
// One task per (batch, channel) row. The row is swept once per tap (it stays in L1), each sweep a plain loop that
// vectorises; the backward recomputes the pre-activation from x instead of keeping it.
#include <algorithm>
#include <cstdint>
#include <vector>

#include "common.h"

namespace {

using mvsmamba::parallel_for;
using mvsmamba::sigmoid;

constexpr int64_t kMaxWidth = 16;

// pre[t] = bias + sum_j w[j] x[t - K + 1 + j] for t in [0, L): the first K - 1 steps tap by tap, the rest in one
// sweep with the taps in registers (KS = K known at compile time) or one sweep per tap (KS = 0)
template <typename T, int KS>
void convolve_row(const T* x, const T* w, T bias, int64_t width_runtime, int64_t length, T* pre) {
  const int64_t width = KS ? KS : width_runtime, head = std::min<int64_t>(width - 1, length);
  for (int64_t t = 0; t < head; ++t) {
    T acc = bias;
    for (int64_t j = width - 1 - t; j < width; ++j) acc += w[j] * x[t - (width - 1) + j];
    pre[t] = acc;
  }
  if (KS) {
    T taps[KS ? KS : 1];
    for (int j = 0; j < KS; ++j) taps[j] = w[j];
#pragma omp simd
    for (int64_t t = head; t < length; ++t) {
      T acc = bias;
#pragma GCC unroll 16
      for (int j = 0; j < KS; ++j) acc += taps[j] * x[t - (KS - 1) + j];
      pre[t] = acc;
    }
    return;
  }
#pragma omp simd
  for (int64_t t = head; t < length; ++t) pre[t] = bias;
  for (int64_t j = 0; j < width; ++j) {
    const int64_t shift = width - 1 - j;  // tap j reads x[t - shift]
    const T tap = w[j];
#pragma omp simd
    for (int64_t t = std::max(shift, head); t < length; ++t) pre[t] += tap * x[t - shift];
  }
}

template <typename T>
void convolve_row(const T* x, const T* w, T bias, int64_t width, int64_t length, T* pre) {
  if (width == 4) convolve_row<T, 4>(x, w, bias, width, length, pre);  // Mamba's d_conv
  else convolve_row<T, 0>(x, w, bias, width, length, pre);
}

template <typename T>
void forward(const T* x, const T* weight, const T* bias, T* out, int64_t rows, int64_t channels, int64_t length,
             int64_t width, bool silu, int threads) {
  parallel_for(rows, threads, [&](int64_t row) {
    const int64_t c = row % channels;
    T* o = out + row * length;
    convolve_row(x + row * length, weight + c * width, bias ? bias[c] : T(0), width, length, o);
    if (silu) {
#pragma omp simd
      for (int64_t t = 0; t < length; ++t) o[t] = o[t] * sigmoid(o[t]);
    }
  });
}

template <typename T>
void backward(const T* x, const T* weight, const T* bias, const T* grad_out, T* grad_x, T* grad_weight, T* grad_bias,
              int64_t rows, int64_t channels, int64_t length, int64_t width, bool silu, int threads) {
  parallel_for(rows, threads, [&](int64_t row) {
    const int64_t c = row % channels;
    const T* xr = x + row * length;
    const T* g = grad_out + row * length;
    const T* w = weight + c * width;
    std::vector<T> buffer(silu ? length : 0);
    const T* grad_pre = g;  // dLoss / d(pre-activation)
    if (silu) {
      T* gp = buffer.data();
      convolve_row(xr, w, bias ? bias[c] : T(0), width, length, gp);
#pragma omp simd
      for (int64_t t = 0; t < length; ++t) {
        const T a = gp[t], s = sigmoid(a);
        gp[t] = g[t] * s * (T(1) + a * (T(1) - s));
      }
      grad_pre = gp;
    }
    T* gx = grad_x + row * length;
#pragma omp simd
    for (int64_t t = 0; t < length; ++t) gx[t] = T(0);
    for (int64_t j = 0; j < width; ++j) {
      const int64_t shift = width - 1 - j;
      const T tap = w[j];
      T sum = 0;
#pragma omp simd reduction(+ : sum)
      for (int64_t t = shift; t < length; ++t) {
        sum += grad_pre[t] * xr[t - shift];
        gx[t - shift] += tap * grad_pre[t];
      }
      grad_weight[row * width + j] = sum;
    }
    if (grad_bias) {
      T sum = 0;
#pragma omp simd reduction(+ : sum)
      for (int64_t t = 0; t < length; ++t) sum += grad_pre[t];
      grad_bias[row] = sum;
    }
  });
}

}  // namespace

extern "C" {

// Return 0, or 1 when the kernel width is outside [1, 16] (the caller then uses another backend).
#define MVSMAMBA_DEFINE_CONV(SUFFIX, T)                                                                            \
  int mvsmamba_causal_conv1d_forward_##SUFFIX(const T* x, const T* weight, const T* bias, T* out, int64_t batch,   \
                                              int64_t channels, int64_t length, int64_t width, int silu,          \
                                              int threads) {                                                      \
    if (width < 1 || width > kMaxWidth) return 1;                                                                 \
    forward<T>(x, weight, bias, out, batch * channels, channels, length, width, silu != 0, threads);              \
    return 0;                                                                                                     \
  }                                                                                                               \
  int mvsmamba_causal_conv1d_backward_##SUFFIX(const T* x, const T* weight, const T* bias, const T* grad_out,     \
                                               T* grad_x, T* grad_weight, T* grad_bias, int64_t batch,            \
                                               int64_t channels, int64_t length, int64_t width, int silu,         \
                                               int threads) {                                                     \
    if (width < 1 || width > kMaxWidth) return 1;                                                                 \
    backward<T>(x, weight, bias, grad_out, grad_x, grad_weight, grad_bias, batch * channels, channels, length,    \
                width, silu != 0, threads);                                                                       \
    return 0;                                                                                                     \
  }

MVSMAMBA_DEFINE_CONV(f32, float)
MVSMAMBA_DEFINE_CONV(f64, double)

}  // extern "C"
