// Fused CPU kernels for inference (no autograd): Mamba's convolution and selective scan with their
// gates, and the relative layers' row-wise LayerNorm / GELU chains and attention over pair memories.
// Each replaces a sequence of PyTorch ops that would otherwise stream the same tensor through memory
// several times (or, for the scan, issue five small ops per time step). Two more, a GELU and a product
// over a few input features, replace single PyTorch ops whose set-up costs more than their arithmetic.
// Compiled on first use by polaris_planner.kernels; the PyTorch implementations stay the reference and
// the training path.
//
// Built with -O3 -ffast-math -fopenmp and the host's instruction set: the inner loops over channels
// are vectorised (exp and erf as branch-free polynomials, log1p through glibc's vector math library).
// Work is split with at::parallel_for over PyTorch's own OpenMP pool, so torch.set_num_threads
// governs these kernels too. Only compile flags carry -ffast-math: linking with it would set the
// process-wide flush-to-zero mode.

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <tuple>
#include <vector>

namespace {

void check_float_cpu_contiguous(const at::Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu(), name, " must be a CPU tensor");
  TORCH_CHECK(t.scalar_type() == at::kFloat, name, " must be float32, got ", t.scalar_type());
  TORCH_CHECK(t.is_contiguous(), name, " must be contiguous");
}

// erf as a rational function of x on [-4, 4] (outside, erf is +-1 in float32): branch-free, so loops over
// channels vectorise; within a few ulp of erff (the coefficients are Eigen's float erf).
inline float erf_rational(float x) {
  x = std::fmin(std::fmax(x, -4.0f), 4.0f);
  const float x2 = x * x;
  float p = -2.72614225801306e-10f;
  p = p * x2 + 2.77068142495902e-08f;
  p = p * x2 - 2.10102402082508e-06f;
  p = p * x2 - 5.69250639462346e-05f;
  p = p * x2 - 7.34990630326855e-04f;
  p = p * x2 - 2.95459980854025e-03f;
  p = p * x2 - 1.60960333262415e-02f;
  float q = -1.45660718464996e-05f;
  q = q * x2 - 2.13374055278905e-04f;
  q = q * x2 - 1.68282697438203e-03f;
  q = q * x2 - 7.37332916720468e-03f;
  q = q * x2 - 1.42647390514189e-02f;
  return x * p / q;
}

// exp by range reduction (x = n ln2 + r, |r| <= ln2 / 2) and a degree-6 Taylor polynomial, scaled by
// 2^n built in the exponent bits: branch-free, so it vectorises inline; within 3e-7 relative of exp
// (about 2 ulp, as glibc's vector expf's 2e-7) and half its cost here. Inputs are clamped to
// [-87, 88], where float32 exp neither underflows to denormals nor overflows.
inline float exp_poly(float x) {
  x = std::fmin(std::fmax(x, -87.0f), 88.0f);
  const float n = std::nearbyint(x * 1.44269504088896341f);
  const float r = (x - n * 0.693145751953125f) - n * 1.428606765330187e-06f;  // ln 2 in two parts
  float p = 1.3888889e-3f;
  p = p * r + 8.3333333e-3f;
  p = p * r + 4.1666667e-2f;
  p = p * r + 1.6666667e-1f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  const int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return p * scale;
}

inline float silu(float x) { return x / (1.0f + exp_poly(-x)); }

void check_bool_mask(const at::Tensor& t, int64_t rows, int64_t cols, const char* message) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == at::kBool && t.is_contiguous() && t.dim() == 2 &&
                  t.size(0) == rows && t.size(1) == cols,
              message);
}

inline float gelu(float x) { return 0.5f * x * (1.0f + erf_rational(x * static_cast<float>(M_SQRT1_2))); }

// GELU of a whole tensor, into a new one. PyTorch's CPU GELU runs through oneDNN, whose set-up per call
// (~10-20 us) costs more than the arithmetic on the decoder's and heads' small tensors.
at::Tensor gelu_tensor(const at::Tensor& x) {
  check_float_cpu_contiguous(x, "x");
  at::Tensor out = at::empty_like(x);
  const float* px = x.data_ptr<float>();
  float* po = out.data_ptr<float>();
  at::parallel_for(0, x.numel(), 16384, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) po[i] = gelu(px[i]);
  });
  return out;
}

// y = x W^T + b (then GELU when apply_gelu) for inputs of a few features (the edge MLP's 5, a PointNet's
// 4): each output row is K multiply-add passes of the transposed weight's rows over the output channels.
// A GEMM library's K-blocked kernels and set-up gain nothing at such K, and the GELU is applied while
// the row is in cache. x [..., K]; weight [C, K]; bias [C] -> [..., C].
at::Tensor narrow_linear(const at::Tensor& x, const at::Tensor& weight, const at::Tensor& bias, bool apply_gelu) {
  for (auto [t, name] : {std::pair{x, "x"}, {weight, "weight"}, {bias, "bias"}}) check_float_cpu_contiguous(t, name);
  TORCH_CHECK(x.dim() >= 1 && weight.dim() == 2 && weight.size(1) == x.size(-1),
              "weight must be [out, in] with in = x.size(-1)");
  const int64_t K = weight.size(1), C = weight.size(0), rows = K ? x.numel() / K : 0;
  TORCH_CHECK(bias.numel() == C, "bias must have one value per output");
  std::vector<int64_t> shape(x.sizes().begin(), x.sizes().end());
  shape.back() = C;
  at::Tensor out = at::empty(shape, x.options());
  const at::Tensor transposed = weight.t().contiguous();  // [K, C]
  const float *px = x.data_ptr<float>(), *pw = transposed.data_ptr<float>(), *pb = bias.data_ptr<float>();
  float* po = out.data_ptr<float>();
  at::parallel_for(0, rows, 256, [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      const float* xr = px + row * K;
      float* o = po + row * C;
      for (int64_t c = 0; c < C; ++c) o[c] = pb[c];
      for (int64_t k = 0; k < K; ++k) {
        const float xk = xr[k];
        const float* wk = pw + k * C;
        for (int64_t c = 0; c < C; ++c) o[c] += xk * wk[c];
      }
      if (apply_gelu)
        for (int64_t c = 0; c < C; ++c) o[c] = gelu(o[c]);
    }
  });
  return out;
}

// Mean and inverse standard deviation of one row (biased variance, two passes over values in cache).
inline void row_moments(const float* v, int64_t n, float eps, float& mean, float& rstd) {
  float sum = 0.0f;
  for (int64_t c = 0; c < n; ++c) sum += v[c];
  mean = sum / static_cast<float>(n);
  float sq = 0.0f;
  for (int64_t c = 0; c < n; ++c) {
    const float d = v[c] - mean;
    sq += d * d;
  }
  rstd = 1.0f / std::sqrt(sq / static_cast<float>(n) + eps);
}

// Checks shared by the pair-memory kernels: x [Bt, R, N, D]; key_term [Bt, N, D] and query_term
// [Bt, R, D], each optional; weight, bias [D].
void check_memory_inputs(const at::Tensor& x, const std::optional<at::Tensor>& key_term,
                         const std::optional<at::Tensor>& query_term, const at::Tensor& weight,
                         const at::Tensor& bias) {
  for (auto [t, name] : {std::pair{x, "x"}, {weight, "weight"}, {bias, "bias"}}) check_float_cpu_contiguous(t, name);
  TORCH_CHECK(x.dim() == 4, "x must be [B, rows, keys, D]");
  const int64_t Bt = x.size(0), R = x.size(1), N = x.size(2), D = x.size(3);
  if (key_term) {
    check_float_cpu_contiguous(*key_term, "key_term");
    TORCH_CHECK(key_term->dim() == 3 && key_term->size(0) == Bt && key_term->size(1) == N && key_term->size(2) == D,
                "key_term must be [B, keys, D]");
  }
  if (query_term) {
    check_float_cpu_contiguous(*query_term, "query_term");
    TORCH_CHECK(query_term->dim() == 3 && query_term->size(0) == Bt && query_term->size(1) == R &&
                    query_term->size(2) == D,
                "query_term must be [B, rows, D]");
  }
  TORCH_CHECK(weight.numel() == D && bias.numel() == D, "weight and bias must have D elements");
}

// v <- GELU(LayerNorm(v + kv + qv)) for one row of D values; kv, qv may be null.
inline void add_layer_norm_gelu_row(float* v, const float* kv, const float* qv, const float* w, const float* b,
                                    int64_t D, float eps) {
  if (kv)
    for (int64_t c = 0; c < D; ++c) v[c] += kv[c];
  if (qv)
    for (int64_t c = 0; c < D; ++c) v[c] += qv[c];
  float mean, rstd;
  row_moments(v, D, eps, mean, rstd);
  for (int64_t c = 0; c < D; ++c) v[c] = gelu((v[c] - mean) * rstd * w[c] + b[c]);
}

// In place: x <- GELU(LayerNorm(x + key_term + query_term)), the relative layer's pair memory (and,
// without the terms, a PointNet's LayerNorm + GELU). x [Bt, R, N, D]; key_term [Bt, N, D] or none;
// query_term [Bt, R, D] or none; weight, bias [D].
void add_layer_norm_gelu_(at::Tensor& x, const std::optional<at::Tensor>& key_term,
                          const std::optional<at::Tensor>& query_term, const at::Tensor& weight,
                          const at::Tensor& bias, double eps) {
  check_memory_inputs(x, key_term, query_term, weight, bias);
  const int64_t Bt = x.size(0), R = x.size(1), N = x.size(2), D = x.size(3);
  float* px = x.data_ptr<float>();
  const float* pk = key_term ? key_term->data_ptr<float>() : nullptr;
  const float* pq = query_term ? query_term->data_ptr<float>() : nullptr;
  const float *pw = weight.data_ptr<float>(), *pb = bias.data_ptr<float>();
  const float e = static_cast<float>(eps);
  at::parallel_for(0, Bt * R * N, 64, [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      const int64_t n = row % N, r = (row / N) % R, b = row / (N * R);
      add_layer_norm_gelu_row(px + row * D, pk ? pk + (b * N + n) * D : nullptr, pq ? pq + (b * R + r) * D : nullptr,
                              pw, pb, D, e);
    }
  });
}

// In place: x <- LayerNorm_2(residual + GELU(LayerNorm_1(x + bias))), the residual edge update, with x the
// bias-free product of the edge projection (adding its bias here saves the pass that addmm spends copying
// it). Writing over x, which this pass reads anyway, instead of a fresh tensor spares the memory traffic
// of bringing a new 3 MB block into cache. x, residual [..., D]; bias and the norms' parameters [D].
void bias_layer_norm_gelu_residual_layer_norm_(at::Tensor& x, const at::Tensor& bias, const at::Tensor& residual,
                                               const at::Tensor& weight1, const at::Tensor& bias1, double eps1,
                                               const at::Tensor& weight2, const at::Tensor& bias2, double eps2) {
  for (auto [t, name] : {std::pair{x, "x"}, {bias, "bias"}, {residual, "residual"}, {weight1, "weight1"},
                         {bias1, "bias1"}, {weight2, "weight2"}, {bias2, "bias2"}})
    check_float_cpu_contiguous(t, name);
  TORCH_CHECK(x.sizes() == residual.sizes() && x.dim() >= 1, "x and residual must have the same shape");
  const int64_t D = x.size(-1), rows = x.numel() / std::max<int64_t>(D, 1);
  for (const at::Tensor& p : {bias, weight1, bias1, weight2, bias2})
    TORCH_CHECK(p.numel() == D, "bias and norm parameters must have D elements");
  float* px = x.data_ptr<float>();
  const float *pbias = bias.data_ptr<float>(), *pr = residual.data_ptr<float>();
  const float *w1 = weight1.data_ptr<float>(), *b1 = bias1.data_ptr<float>();
  const float *w2 = weight2.data_ptr<float>(), *b2 = bias2.data_ptr<float>();
  const float e1 = static_cast<float>(eps1), e2 = static_cast<float>(eps2);
  at::parallel_for(0, rows, 64, [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      float* o = px + row * D;
      const float* res = pr + row * D;
      for (int64_t c = 0; c < D; ++c) o[c] += pbias[c];
      float mean, rstd;
      row_moments(o, D, e1, mean, rstd);
      for (int64_t c = 0; c < D; ++c) o[c] = res[c] + gelu((o[c] - mean) * rstd * w1[c] + b1[c]);
      row_moments(o, D, e2, mean, rstd);
      for (int64_t c = 0; c < D; ++c) o[c] = (o[c] - mean) * rstd * w2[c] + b2[c];
    }
  });
}

// Attention of one query row over its own pair memories, with the key projection already folded into
// the per-head queries: scores_jh = q_h . m_j, weights = softmax over the valid keys j, and the weighted
// memory sums context_h = sum_j w_jh m_j (the value projection is applied to them afterwards). mem
// [N, D]; q [H, D]; valid [N] -> ctx [H, D], sums [H] (the weights' totals; 0 without a valid key).
// Masked keys are never read. The scratch buffers hold N * H + 2 H floats. Any H and D; the network's
// 8 heads take `attend_row_8_heads`.
inline void attend_row(const float* mem, const float* q, const bool* valid, int64_t N, int64_t D, int64_t H,
                       float* weights, float* best, float* total, float* ctx, float* sums) {
  std::fill(best, best + H, -INFINITY);
  for (int64_t j = 0; j < N; ++j) {
    if (!valid[j]) continue;
    const float* mj = mem + j * D;
    for (int64_t h = 0; h < H; ++h) {
      float dot = 0.0f;
      for (int64_t c = 0; c < D; ++c) dot += q[h * D + c] * mj[c];
      weights[j * H + h] = dot;
      best[h] = std::max(best[h], dot);
    }
  }
  std::fill(total, total + H, 0.0f);
  for (int64_t j = 0; j < N; ++j)
    for (int64_t h = 0; h < H; ++h) {
      const float w = valid[j] ? exp_poly(weights[j * H + h] - best[h]) : 0.0f;
      weights[j * H + h] = w;
      total[h] += w;
    }
  for (int64_t h = 0; h < H; ++h) total[h] = total[h] > 0.0f ? 1.0f / total[h] : 0.0f;
  std::fill(ctx, ctx + H * D, 0.0f);
  std::fill(sums, sums + H, 0.0f);
  for (int64_t j = 0; j < N; ++j) {
    if (!valid[j]) continue;
    const float* mj = mem + j * D;
    for (int64_t h = 0; h < H; ++h) {
      const float wj = weights[j * H + h] * total[h];
      sums[h] += wj;
      for (int64_t c = 0; c < D; ++c) ctx[h * D + c] += wj * mj[c];
    }
  }
}

// `attend_row` for 8 heads and D a multiple of 32, register-blocked with GCC/Clang vector extensions
// (16-lane vectors, unaligned loads): the scores of two keys at a time (16 accumulator chains share each
// query load), reduced by a transpose-add tree of shuffles instead of one horizontal sum per head; the
// softmax as 8-lane vectors over the heads; the context 32 channels at a time for all heads, so its 16
// accumulators stay in registers over the keys instead of being loaded and stored once per key.
constexpr int kLanes = 16, kHeads = 8, kContextChannels = 32;
typedef float lanes_t __attribute__((vector_size(kLanes * sizeof(float)), aligned(alignof(float))));
typedef float heads_t __attribute__((vector_size(kHeads * sizeof(float)), aligned(alignof(float))));

inline lanes_t load_lanes(const float* p) { return *reinterpret_cast<const lanes_t*>(p); }

// The 8 lane sums of acc[0..7], one per head.
inline heads_t sum_lanes_per_head(const lanes_t* acc) {
  lanes_t pairs[4], quads[2];
  for (int p = 0; p < 4; ++p)  // lanes 0-7: head 2p folded to 8 partial sums; lanes 8-15: head 2p + 1
    pairs[p] = __builtin_shufflevector(acc[2 * p], acc[2 * p + 1], 0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21,
                                       22, 23) +
               __builtin_shufflevector(acc[2 * p], acc[2 * p + 1], 8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28,
                                       29, 30, 31);
  for (int q = 0; q < 2; ++q)  // 4 partial sums for each of heads 4q .. 4q + 3
    quads[q] = __builtin_shufflevector(pairs[2 * q], pairs[2 * q + 1], 0, 1, 2, 3, 8, 9, 10, 11, 16, 17, 18, 19, 24,
                                       25, 26, 27) +
               __builtin_shufflevector(pairs[2 * q], pairs[2 * q + 1], 4, 5, 6, 7, 12, 13, 14, 15, 20, 21, 22, 23, 28,
                                       29, 30, 31);
  const lanes_t twos =  // 2 partial sums for each of heads 0 .. 7
      __builtin_shufflevector(quads[0], quads[1], 0, 1, 4, 5, 8, 9, 12, 13, 16, 17, 20, 21, 24, 25, 28, 29) +
      __builtin_shufflevector(quads[0], quads[1], 2, 3, 6, 7, 10, 11, 14, 15, 18, 19, 22, 23, 26, 27, 30, 31);
  return __builtin_shufflevector(twos, twos, 0, 2, 4, 6, 8, 10, 12, 14) +
         __builtin_shufflevector(twos, twos, 1, 3, 5, 7, 9, 11, 13, 15);
}

// Scores of the 8 heads for keys m0 and m1 (m1 may be m0).
inline void head_scores(const float* q, const float* m0, const float* m1, int64_t D, heads_t& s0, heads_t& s1) {
  lanes_t acc0[kHeads] = {}, acc1[kHeads] = {};
  for (int64_t c = 0; c < D; c += kLanes) {
    const lanes_t a = load_lanes(m0 + c), b = load_lanes(m1 + c);
    for (int h = 0; h < kHeads; ++h) {
      const lanes_t qh = load_lanes(q + h * D + c);
      acc0[h] += qh * a;
      acc1[h] += qh * b;
    }
  }
  s0 = sum_lanes_per_head(acc0);
  s1 = sum_lanes_per_head(acc1);
}

inline heads_t exp_heads(heads_t x) {
  heads_t out;
  for (int h = 0; h < kHeads; ++h) out[h] = exp_poly(x[h]);
  return out;
}

inline void attend_row_8_heads(const float* mem, const float* q, const bool* valid, int64_t N, int64_t D,
                               heads_t* weights, int64_t* keys, float* ctx, float* sums) {
  int64_t count = 0;  // the valid keys, in order
  for (int64_t j = 0; j < N; ++j)
    if (valid[j]) keys[count++] = j;
  heads_t best = heads_t{} - INFINITY;
  for (int64_t i = 0; i < count; i += 2) {
    const int64_t second = i + 1 < count ? i + 1 : i;
    heads_t s0, s1;
    head_scores(q, mem + keys[i] * D, mem + keys[second] * D, D, s0, s1);
    weights[i] = s0;
    weights[second] = s1;
    best = best > s0 ? best : s0;
    best = best > s1 ? best : s1;
  }
  heads_t total = {};
  for (int64_t i = 0; i < count; ++i) {
    weights[i] = exp_heads(weights[i] - best);
    total += weights[i];
  }
  const heads_t scale = total > 0.0f ? 1.0f / total : heads_t{};
  heads_t weight_sum = {};
  for (int64_t i = 0; i < count; ++i) {
    weights[i] *= scale;
    weight_sum += weights[i];
  }
  for (int h = 0; h < kHeads; ++h) sums[h] = weight_sum[h];
  for (int64_t c0 = 0; c0 < D; c0 += kContextChannels) {
    lanes_t lo[kHeads] = {}, hi[kHeads] = {};
    for (int64_t i = 0; i < count; ++i) {
      const float* mj = mem + keys[i] * D + c0;
      const lanes_t a = load_lanes(mj), b = load_lanes(mj + kLanes);
      for (int h = 0; h < kHeads; ++h) {
        lo[h] += weights[i][h] * a;
        hi[h] += weights[i][h] * b;
      }
    }
    for (int h = 0; h < kHeads; ++h) {
      *reinterpret_cast<lanes_t*>(ctx + h * D + c0) = lo[h];
      *reinterpret_cast<lanes_t*>(ctx + h * D + c0 + kLanes) = hi[h];
    }
  }
}

// The relative layer's pair memories and the attention over them, row by row so that each query
// row's memories are still in cache when its attention reads them: in place
// x <- GELU(LayerNorm(x + key_term + query_term)) (kept: the edge update needs it), and
// (context [Bt, R, H, D], weight_sum [Bt, R, H, 1]) of the attention of q_mem [Bt, R, H, D] over
// them. x [Bt, R, N, D]; key_term [Bt, N, D]; query_term [Bt, R, D]; key_valid [Bt, N] bool.
std::tuple<at::Tensor, at::Tensor> pair_memory_attention_(at::Tensor& x, const at::Tensor& key_term,
                                                          const at::Tensor& query_term, const at::Tensor& weight,
                                                          const at::Tensor& bias, double eps, const at::Tensor& q_mem,
                                                          const at::Tensor& key_valid) {
  check_memory_inputs(x, key_term, query_term, weight, bias);
  check_float_cpu_contiguous(q_mem, "q_mem");
  const int64_t Bt = x.size(0), R = x.size(1), N = x.size(2), D = x.size(3);
  TORCH_CHECK(q_mem.dim() == 4 && q_mem.size(0) == Bt && q_mem.size(1) == R && q_mem.size(3) == D,
              "q_mem must be [B, rows, heads, D]");
  const int64_t H = q_mem.size(2);
  check_bool_mask(key_valid, Bt, N, "key_valid must be a contiguous bool [B, keys] CPU tensor");
  at::Tensor context = at::empty({Bt, R, H, D}, x.options());
  at::Tensor weight_sum = at::empty({Bt, R, H, 1}, x.options());
  float* px = x.data_ptr<float>();
  const float *pk = key_term.data_ptr<float>(), *pq = query_term.data_ptr<float>();
  const float *pw = weight.data_ptr<float>(), *pb = bias.data_ptr<float>(), *pqm = q_mem.data_ptr<float>();
  const bool* pv = key_valid.data_ptr<bool>();
  float *pc = context.data_ptr<float>(), *ps = weight_sum.data_ptr<float>();
  const float e = static_cast<float>(eps);
  const bool eight_heads = H == kHeads && D % kContextChannels == 0;
  at::parallel_for(0, Bt * R, 4, [&](int64_t begin, int64_t end) {
    std::vector<float> scratch(eight_heads ? 0 : N * H + 2 * H);
    std::vector<heads_t> head_weights(eight_heads ? N : 0);
    std::vector<int64_t> keys(eight_heads ? N : 0);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / R;
      float* mem = px + row * N * D;
      for (int64_t n = 0; n < N; ++n)
        add_layer_norm_gelu_row(mem + n * D, pk + (b * N + n) * D, pq + row * D, pw, pb, D, e);
      if (eight_heads)
        attend_row_8_heads(mem, pqm + row * H * D, pv + b * N, N, D, head_weights.data(), keys.data(),
                           pc + row * H * D, ps + row * H);
      else
        attend_row(mem, pqm + row * H * D, pv + b * N, N, D, H, scratch.data(), scratch.data() + N * H,
                   scratch.data() + N * H + H, pc + row * H * D, ps + row * H);
    }
  });
  return {context, weight_sum};
}

// Mamba's causal depthwise convolution + SiLU, for every scan direction, read straight from in_proj's
// output. xz [L, B, 2d] (x = first half, zeroed at invalid steps); weight [K, d, W]; bias [K, d];
// valid [B, L] bool -> u [K, L, B, d]. Direction 1 (when K = 2) runs on the time-reversed sequence.
at::Tensor mamba_conv_silu(const at::Tensor& xz, const at::Tensor& weight, const at::Tensor& bias,
                           const at::Tensor& valid) {
  for (auto [t, name] : {std::pair{xz, "xz"}, {weight, "weight"}, {bias, "bias"}}) check_float_cpu_contiguous(t, name);
  TORCH_CHECK(xz.dim() == 3 && xz.size(2) % 2 == 0, "xz must be [L, B, 2d]");
  const int64_t L = xz.size(0), B = xz.size(1), d = xz.size(2) / 2;
  TORCH_CHECK(weight.dim() == 3 && weight.size(1) == d && (weight.size(0) == 1 || weight.size(0) == 2),
              "weight must be [K, d, W] with K = 1 or 2");
  const int64_t K = weight.size(0), W = weight.size(2);
  TORCH_CHECK(bias.dim() == 2 && bias.size(0) == K && bias.size(1) == d, "bias must be [K, d]");
  check_bool_mask(valid, B, L, "valid must be a contiguous bool [B, L] CPU tensor");
  at::Tensor u = at::empty({K, L, B, d}, xz.options());
  const at::Tensor taps = weight.transpose(1, 2).contiguous();  // [K, W, d]: each tap's weights contiguous
  const float *px = xz.data_ptr<float>(), *pw = taps.data_ptr<float>(), *pb = bias.data_ptr<float>();
  const bool* pv = valid.data_ptr<bool>();
  float* pu = u.data_ptr<float>();
  at::parallel_for(0, K * L * B, 16, [&](int64_t begin, int64_t end) {
    std::vector<float> acc(d);
    for (int64_t task = begin; task < end; ++task) {
      const int64_t k = task / (L * B), t = (task / B) % L, b = task % B;
      const float *wk = pw + k * W * d, *bk = pb + k * d;
      for (int64_t c = 0; c < d; ++c) acc[c] = bk[c];
      for (int64_t i = 0; i < W; ++i) {
        const int64_t s = t - (W - 1) + i;  // step of the direction's own sequence
        if (s < 0) continue;
        const int64_t step = k == 0 ? s : L - 1 - s;  // the same step in original time
        if (!pv[b * L + step]) continue;
        const float* xs = px + (step * B + b) * 2 * d;
        for (int64_t c = 0; c < d; ++c) acc[c] += wk[i * d + c] * xs[c];
      }
      float* out = pu + ((k * L + t) * B + b) * d;
      for (int64_t c = 0; c < d; ++c) out[c] = silu(acc[c]);
    }
  });
  return u;
}

// The rest of a Mamba mixer after x_proj and dt_proj, per sequence: delta = softplus(dt) (0 at invalid
// steps), the selective scan of every direction (direction 1 time-reversed, added back in original
// time), the D skip, the SiLU(z) gate, and 0 at invalid steps.
// u, dt [K, L, B, d]; A [K, N, d]; x_dbl [K, L * B, R + 2N] (B at offset R, C at R + N); D [K, d];
// xz [L, B, 2d] (z = second half); valid [B, L] bool -> y [L, B, d].
at::Tensor mamba_scan_gate(const at::Tensor& u, const at::Tensor& dt, const at::Tensor& A, const at::Tensor& x_dbl,
                           int64_t bc_offset, const at::Tensor& D, const at::Tensor& xz, const at::Tensor& valid) {
  for (auto [t, name] : {std::pair{u, "u"}, {dt, "dt"}, {A, "A"}, {x_dbl, "x_dbl"}, {D, "D"}, {xz, "xz"}})
    check_float_cpu_contiguous(t, name);
  TORCH_CHECK(u.dim() == 4 && dt.sizes() == u.sizes(), "u and dt must be [K, L, B, d] alike");
  const int64_t K = u.size(0), L = u.size(1), B = u.size(2), d = u.size(3), N = A.size(1);
  TORCH_CHECK(A.dim() == 3 && A.size(0) == K && A.size(2) == d, "A must be [K, N, d]");
  TORCH_CHECK(x_dbl.dim() == 3 && x_dbl.size(0) == K && x_dbl.size(1) == L * B && x_dbl.size(2) >= bc_offset + 2 * N &&
                  bc_offset >= 0,
              "x_dbl must be [K, L * B, R + 2N]");
  TORCH_CHECK(D.dim() == 2 && D.size(0) == K && D.size(1) == d, "D must be [K, d]");
  TORCH_CHECK(xz.dim() == 3 && xz.size(0) == L && xz.size(1) == B && xz.size(2) == 2 * d, "xz must be [L, B, 2d]");
  check_bool_mask(valid, B, L, "valid must be a contiguous bool [B, L] CPU tensor");
  at::Tensor y = at::zeros({L, B, d}, u.options());
  const float *pu = u.data_ptr<float>(), *pdt = dt.data_ptr<float>(), *pA = A.data_ptr<float>();
  const float *pxd = x_dbl.data_ptr<float>(), *pD = D.data_ptr<float>(), *pxz = xz.data_ptr<float>();
  const bool* pv = valid.data_ptr<bool>();
  float* py = y.data_ptr<float>();
  const int64_t row_width = x_dbl.size(2);
  at::parallel_for(0, B, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> state(N * d), delta(d), dx(d), out(d);
    for (int64_t b = begin; b < end; ++b) {
      for (int64_t k = 0; k < K; ++k) {
        std::fill(state.begin(), state.end(), 0.0f);
        const float *Ak = pA + k * N * d, *Dk = pD + k * d;
        for (int64_t t = 0; t < L; ++t) {
          const int64_t step = k == 0 ? t : L - 1 - t;  // original time
          const int64_t row = (k * L + t) * B + b;
          const float *ut = pu + row * d, *dtt = pdt + row * d;
          const float* Bt = pxd + (k * L * B + t * B + b) * row_width + bc_offset;
          const float* Ct = Bt + N;
          if (pv[b * L + step]) {
            for (int64_t c = 0; c < d; ++c) {
              const float raw = dtt[c];
              delta[c] = raw > 20.0f ? raw : log1pf(exp_poly(raw));  // torch's softplus (threshold 20)
            }
          } else {
            std::fill(delta.begin(), delta.end(), 0.0f);
          }
          for (int64_t c = 0; c < d; ++c) {
            dx[c] = delta[c] * ut[c];
            out[c] = Dk[c] * ut[c];
          }
          for (int64_t n = 0; n < N; ++n) {
            const float bn = Bt[n], cn = Ct[n];
            const float* An = Ak + n * d;
            float* h = state.data() + n * d;
            for (int64_t c = 0; c < d; ++c) {
              h[c] = exp_poly(delta[c] * An[c]) * h[c] + dx[c] * bn;
              out[c] += cn * h[c];
            }
          }
          float* yt = py + (step * B + b) * d;
          for (int64_t c = 0; c < d; ++c) yt[c] += out[c];
        }
      }
      for (int64_t t = 0; t < L; ++t) {
        float* yt = py + (t * B + b) * d;
        if (!pv[b * L + t]) {
          std::fill(yt, yt + d, 0.0f);
          continue;
        }
        const float* z = pxz + (t * B + b) * 2 * d + d;
        for (int64_t c = 0; c < d; ++c) yt[c] *= silu(z[c]);
      }
    }
  });
  return y;
}

}  // namespace

TORCH_LIBRARY(polaris_cpu, m) {
  m.def("add_layer_norm_gelu_(Tensor(a!) x, Tensor? key_term, Tensor? query_term, Tensor weight, Tensor bias, float eps) "
        "-> ()",
        &add_layer_norm_gelu_);
  m.def("bias_layer_norm_gelu_residual_layer_norm_(Tensor(a!) x, Tensor bias, Tensor residual, Tensor weight1, "
        "Tensor bias1, float eps1, Tensor weight2, Tensor bias2, float eps2) -> ()",
        &bias_layer_norm_gelu_residual_layer_norm_);
  m.def("gelu(Tensor x) -> Tensor", &gelu_tensor);
  m.def("narrow_linear(Tensor x, Tensor weight, Tensor bias, bool apply_gelu) -> Tensor", &narrow_linear);
  m.def("mamba_conv_silu(Tensor xz, Tensor weight, Tensor bias, Tensor valid) -> Tensor", &mamba_conv_silu);
  m.def("mamba_scan_gate(Tensor u, Tensor dt, Tensor A, Tensor x_dbl, int bc_offset, Tensor D, Tensor xz, Tensor valid) "
        "-> Tensor",
        &mamba_scan_gate);
  m.def("pair_memory_attention_(Tensor(a!) x, Tensor key_term, Tensor query_term, Tensor weight, Tensor bias, "
        "float eps, Tensor q_mem, Tensor key_valid) -> (Tensor, Tensor)",
        &pair_memory_attention_);
}
