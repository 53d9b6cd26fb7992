// The work between SwiftDiff's channel products, in two passes a half-block where torch runs a
// dozen operators: built and loaded by swiftdiff/models/fused.py, which says what each replaces.
// Shapes: the residual stream h, a branch's output y and a normalised stream z are (batch, tokens,
// dim), float32, contiguous; the token MLP's w1, w2 are (tokens, tokens) and b1, b2 (tokens); the
// gate's squeeze is (hidden, tokens) and excite (tokens, hidden); a layer norm's weight and bias (dim).
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/cpu/vec/vec.h>
#include <ATen/MemoryOverlap.h>
#include <ATen/ops/empty_like.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <vector>

namespace {

using Vec = at::vec::Vectorized<float>;
constexpr float kSqrtHalf = 0.70710678118654752440f;
constexpr int64_t kMaxTokens = 32;

void check_stream(const at::Tensor& x, const char* name) {
  TORCH_CHECK(x.dim() == 3 && x.is_contiguous() && x.scalar_type() == at::kFloat, name,
              " must be a contiguous float32 (batch, tokens, dim) tensor");
}

at::Tensor float_matrix(const at::Tensor& x, int64_t rows, int64_t columns, const char* name) {
  TORCH_CHECK(x.numel() == rows * columns && x.scalar_type() == at::kFloat, name, " must hold ", rows, " x ",
              columns, " float32 values");
  return x.contiguous();
}

inline Vec gelu(const Vec& x) {  // the exact GELU, torch's default: x / 2 (1 + erf(x / sqrt 2))
  return x * Vec(0.5f) * (Vec(1.0f) + (x * Vec(kSqrtHalf)).erf());
}

inline float gelu(float x) { return 0.5f * x * (1.0f + std::erf(x * kSqrtHalf)); }

inline float horizontal_sum(const Vec& v) {
  float lanes[Vec::size()];
  v.store(lanes);
  float sum = 0.0f;
  for (int i = 0; i < Vec::size(); ++i) sum += lanes[i];
  return sum;
}

// A register tile of a token product: out[i, :] = bias[i] + sum_k w[i, k] x[k, :] for kRows
// rows i of w (tokens x tokens, row-major) and kColumns vectors of channels; x's and out's rows are
// `x_stride` and `out_stride` floats apart. Every accumulator stays in a register over the sum (an
// array indexed in a loop the compiler keeps would live on the stack: token mixing then ran at an
// eighth of the square product's rate).
template <int kRows, int kColumns>
inline void token_product_tile(const float* w, int64_t tokens, const float* bias, const float* x, int64_t x_stride,
                               float* out, int64_t out_stride) {
  Vec acc[kRows][kColumns];
#pragma GCC unroll 16
  for (int i = 0; i < kRows; ++i) {
#pragma GCC unroll 16
    for (int j = 0; j < kColumns; ++j) acc[i][j] = Vec(bias[i]);
  }
  for (int64_t k = 0; k < tokens; ++k) {
    Vec column[kColumns];
#pragma GCC unroll 16
    for (int j = 0; j < kColumns; ++j) column[j] = Vec::loadu(x + k * x_stride + j * Vec::size());
#pragma GCC unroll 16
    for (int i = 0; i < kRows; ++i) {
      const Vec weight(w[i * tokens + k]);
#pragma GCC unroll 16
      for (int j = 0; j < kColumns; ++j) acc[i][j] = at::vec::fmadd(weight, column[j], acc[i][j]);
    }
  }
#pragma GCC unroll 16
  for (int i = 0; i < kRows; ++i) {
#pragma GCC unroll 16
    for (int j = 0; j < kColumns; ++j) acc[i][j].store(out + i * out_stride + j * Vec::size());
  }
}

// Tiles as large as the vector registers hold: kTileRows x kTileColumns accumulators plus a row of
// x and a weight (AVX-512 has 32 registers of 16 floats, AVX2 16 of 8).
constexpr int kTileRows = Vec::size() >= 16 ? 7 : 3;
constexpr int kTileColumns = 3;

// out = bias + w x for every token row, in tiles of kTileRows and then single rows.
template <int kColumns>
inline void token_product(const float* w, int64_t tokens, const float* bias, const float* x, int64_t x_stride,
                          float* out, int64_t out_stride) {
  int64_t i = 0;
  for (; i + kTileRows <= tokens; i += kTileRows) {
    token_product_tile<kTileRows, kColumns>(w + i * tokens, tokens, bias + i, x, x_stride, out + i * out_stride,
                                            out_stride);
  }
  for (; i < tokens; ++i) {
    token_product_tile<1, kColumns>(w + i * tokens, tokens, bias + i, x, x_stride, out + i * out_stride, out_stride);
  }
}

// kColumns vectors of channels of token mixing: y[:, d] = w2 gelu(w1 z[:, d] + b1) + b2, the hidden
// values in a buffer in the cache between the two products.
template <int kColumns>
inline void mix_token_vectors(const float* z, float* y, int64_t dim, int64_t tokens, const float* w1,
                              const float* b1, const float* w2, const float* b2) {
  constexpr int64_t width = kColumns * Vec::size();
  alignas(64) float hidden[kMaxTokens * width];
  token_product<kColumns>(w1, tokens, b1, z, dim, hidden, width);
  for (int64_t v = 0; v < tokens * width; v += Vec::size()) gelu(Vec::loadu(hidden + v)).store(hidden + v);
  token_product<kColumns>(w2, tokens, b2, hidden, width, y, dim);
}

// The same for one channel: the last channels of a width that is not a multiple of the vector's.
inline void mix_token_channel(const float* z, float* y, int64_t dim, int64_t tokens, const float* w1,
                              const float* b1, const float* w2, const float* b2) {
  float hidden[kMaxTokens];
  for (int64_t i = 0; i < tokens; ++i) {
    float acc = b1[i];
    for (int64_t k = 0; k < tokens; ++k) acc += w1[i * tokens + k] * z[k * dim];
    hidden[i] = gelu(acc);
  }
  for (int64_t i = 0; i < tokens; ++i) {
    float acc = b2[i];
    for (int64_t k = 0; k < tokens; ++k) acc += w2[i * tokens + k] * hidden[k];
    y[i * dim] = acc;
  }
}

// y[b] = w2 gelu(w1 z[b] + b1) + b2, token mixing over every channel; each (batch, block of
// channels) is one task.
at::Tensor mix_tokens(const at::Tensor& z, const at::Tensor& w1, const at::Tensor& b1, const at::Tensor& w2,
                      const at::Tensor& b2) {
  check_stream(z, "z");
  const int64_t batch = z.size(0), tokens = z.size(1), dim = z.size(2);
  TORCH_CHECK(tokens <= kMaxTokens, "z has ", tokens, " tokens; the kernel takes at most ", kMaxTokens);
  const auto w1c = float_matrix(w1, tokens, tokens, "w1"), w2c = float_matrix(w2, tokens, tokens, "w2");
  const auto b1c = float_matrix(b1, tokens, 1, "b1"), b2c = float_matrix(b2, tokens, 1, "b2");
  const float *w1p = w1c.data_ptr<float>(), *w2p = w2c.data_ptr<float>();
  const float *b1p = b1c.data_ptr<float>(), *b2p = b2c.data_ptr<float>();
  constexpr int64_t block = 4 * kTileColumns * Vec::size();
  const int64_t blocks = (dim + block - 1) / block;
  at::Tensor y = at::empty_like(z);
  const float* zp = z.data_ptr<float>();
  float* yp = y.data_ptr<float>();
  at::parallel_for(0, batch * blocks, 1, [&](int64_t begin, int64_t end) {
    for (int64_t task = begin; task < end; ++task) {
      const int64_t b = task / blocks, start = (task % blocks) * block, stop = std::min(start + block, dim);
      const float* zb = zp + b * tokens * dim;
      float* yb = yp + b * tokens * dim;
      int64_t d = start;
      for (; d + kTileColumns * Vec::size() <= stop; d += kTileColumns * Vec::size()) {
        mix_token_vectors<kTileColumns>(zb + d, yb + d, dim, tokens, w1p, b1p, w2p, b2p);
      }
      for (; d + Vec::size() <= stop; d += Vec::size()) {
        mix_token_vectors<1>(zb + d, yb + d, dim, tokens, w1p, b1p, w2p, b2p);
      }
      for (; d < stop; ++d) mix_token_channel(zb + d, yb + d, dim, tokens, w1p, b1p, w2p, b2p);
    }
  });
  return y;
}

// h += y * gate(y), in place, the squeeze-excitation gate of each token from every token's channel
// mean; then, where z is given, z = the layer norm of h over its channels (weight w, bias b).
void add_gated(at::Tensor& h, const at::Tensor& y, const at::Tensor& squeeze, const at::Tensor& excite,
               const float* wp, const float* bp, float eps, float* zp) {
  check_stream(h, "h");
  check_stream(y, "y");
  TORCH_CHECK(h.sizes() == y.sizes(), "h and y differ in shape");
  at::assert_no_partial_overlap(h, y);
  const int64_t batch = h.size(0), tokens = h.size(1), dim = h.size(2), rows = batch * tokens;
  const int64_t hidden = squeeze.size(0);
  const auto sq = float_matrix(squeeze, hidden, tokens, "squeeze"), ex = float_matrix(excite, tokens, hidden, "excite");
  float* hp = h.data_ptr<float>();
  const float* yp = y.data_ptr<float>();

  std::vector<float> gate(rows);
  at::parallel_for(0, rows, 8, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const float* row = yp + r * dim;
      Vec acc(0.0f);
      int64_t d = 0;
      for (; d + Vec::size() <= dim; d += Vec::size()) acc = acc + Vec::loadu(row + d);
      float sum = horizontal_sum(acc);
      for (; d < dim; ++d) sum += row[d];
      gate[r] = sum / dim;
    }
  });
  const float *sqp = sq.data_ptr<float>(), *exp_ = ex.data_ptr<float>();
  std::vector<float> squeezed(hidden), logits(tokens);
  for (int64_t b = 0; b < batch; ++b) {
    float* g = gate.data() + b * tokens;
    for (int64_t s = 0; s < hidden; ++s) {
      float acc = 0.0f;
      for (int64_t t = 0; t < tokens; ++t) acc += sqp[s * tokens + t] * g[t];
      squeezed[s] = std::max(acc, 0.0f);
    }
    for (int64_t t = 0; t < tokens; ++t) {
      float acc = 0.0f;
      for (int64_t s = 0; s < hidden; ++s) acc += exp_[t * hidden + s] * squeezed[s];
      logits[t] = acc;
    }
    for (int64_t t = 0; t < tokens; ++t) g[t] = 1.0f / (1.0f + std::exp(-logits[t]));
  }

  at::parallel_for(0, rows, 8, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      float* hr = hp + r * dim;
      const float* yr = yp + r * dim;
      const Vec g(gate[r]);
      Vec acc(0.0f);
      int64_t d = 0;
      for (; d + Vec::size() <= dim; d += Vec::size()) {
        const Vec x = at::vec::fmadd(Vec::loadu(yr + d), g, Vec::loadu(hr + d));
        x.store(hr + d);
        acc = acc + x;
      }
      float sum = horizontal_sum(acc);
      for (; d < dim; ++d) sum += (hr[d] += yr[d] * gate[r]);
      if (zp == nullptr) continue;
      const float mean = sum / dim;  // the row is in the cache: a second pass for the variance
      Vec squares(0.0f);
      for (d = 0; d + Vec::size() <= dim; d += Vec::size()) {
        const Vec centred = Vec::loadu(hr + d) - Vec(mean);
        squares = at::vec::fmadd(centred, centred, squares);
      }
      float variance = horizontal_sum(squares);
      for (; d < dim; ++d) variance += (hr[d] - mean) * (hr[d] - mean);
      const float rstd = 1.0f / std::sqrt(variance / dim + eps);
      float* zr = zp + r * dim;
      for (d = 0; d + Vec::size() <= dim; d += Vec::size()) {
        const Vec normed = (Vec::loadu(hr + d) - Vec(mean)) * Vec(rstd);
        at::vec::fmadd(normed, Vec::loadu(wp + d), Vec::loadu(bp + d)).store(zr + d);
      }
      for (; d < dim; ++d) zr[d] = (hr[d] - mean) * rstd * wp[d] + bp[d];
    }
  });
}

// h += y * gate(y) in place, and the next product's input: the layer norm of the new h.
at::Tensor gated_residual_norm(at::Tensor h, const at::Tensor& y, const at::Tensor& squeeze, const at::Tensor& excite,
                               const at::Tensor& weight, const at::Tensor& bias, double eps) {
  const int64_t dim = h.dim() == 3 ? h.size(2) : 0;
  const auto wc = float_matrix(weight, dim, 1, "weight"), bc = float_matrix(bias, dim, 1, "bias");
  at::Tensor z = at::empty_like(h);
  add_gated(h, y, squeeze, excite, wc.data_ptr<float>(), bc.data_ptr<float>(), static_cast<float>(eps),
            z.data_ptr<float>());
  return z;
}

// h += y * gate(y) in place, with no norm after it: the last block's.
void gated_residual_(at::Tensor h, const at::Tensor& y, const at::Tensor& squeeze, const at::Tensor& excite) {
  add_gated(h, y, squeeze, excite, nullptr, nullptr, 0.0f, nullptr);
}

}  // namespace

TORCH_LIBRARY(swiftdiff_fused, m) {
  m.def("mix_tokens(Tensor z, Tensor w1, Tensor b1, Tensor w2, Tensor b2) -> Tensor");
  m.def(
      "gated_residual_norm(Tensor(a!) h, Tensor y, Tensor squeeze, Tensor excite, Tensor weight, Tensor bias, "
      "float eps) -> Tensor");
  m.def("gated_residual_(Tensor(a!) h, Tensor y, Tensor squeeze, Tensor excite) -> ()");
}

TORCH_LIBRARY_IMPL(swiftdiff_fused, CPU, m) {
  m.impl("mix_tokens", &mix_tokens);
  m.impl("gated_residual_norm", &gated_residual_norm);
  m.impl("gated_residual_", &gated_residual_);
}
