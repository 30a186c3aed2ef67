// Fused CPU kernels for inference (no autograd). The relative layers' pair work, the edge MLP, the map
// PointNets and Mamba's mixers run through one register-tiled product (`row_product`) over blocks of
// rows small enough to stay in cache (a query row, a map element, a sequence), and apply their LayerNorm
// / GELU chains, attention, pooling or selective scan to each block before it leaves, so no pair-,
// point- or step-sized temporary is ever written to memory. A GELU and a product over a few rows
// replace single PyTorch ops whose set-up or weight packing costs more than their arithmetic. Compiled
// on first use by polaris_planner.kernels; the PyTorch implementations stay the reference and the
// training path.
//
// Built with -O3 -ffast-math -fopenmp and the host's instruction set: the inner loops over channels
// are vectorised (exp and erf as branch-free polynomials, log1p through glibc's vector math library).
// Work is split over PyTorch's own OpenMP pool (at::parallel_for; the large kernels hand out chunks to
// whichever thread is free), so torch.set_num_threads governs these kernels too. Only compile flags
// carry -ffast-math: linking with it would set the process-wide flush-to-zero mode.

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <atomic>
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

// A work queue over [0, n) in chunks of items: each of PyTorch's threads runs `worker(queue)`
// once (building its scratch buffers once) and takes chunks with queue.take(begin, end) until none is
// left. Chunks go to whichever thread is free, so a thread that the shared machine runs slower, or
// that starts late, simply takes fewer; with at::parallel_for's fixed halves every call waits for the
// slower thread.
class ChunkQueue {
 public:
  ChunkQueue(int64_t n, int64_t chunk) : n_(n), chunk_(chunk) {}

  bool take(int64_t& begin, int64_t& end) {
    begin = next_.fetch_add(chunk_, std::memory_order_relaxed);
    if (begin >= n_) return false;
    end = std::min(begin + chunk_, n_);
    return true;
  }

 private:
  const int64_t n_, chunk_;
  std::atomic<int64_t> next_{0};
};

// Chunks of at most max_chunk items, and at least four per thread where n allows (6 query rows on 2
// threads go one by one, not as 4 + 2).
template <typename Worker>
void parallel_chunks(int64_t n, int64_t max_chunk, const Worker& worker) {
  const int64_t threads = std::max<int64_t>(1, at::get_num_threads());
  const int64_t chunk = std::clamp<int64_t>(n / (4 * threads), 1, max_chunk);
  ChunkQueue queue(n, chunk);
  const int64_t workers = std::max<int64_t>(1, std::min<int64_t>(threads, (n + chunk - 1) / chunk));
  at::parallel_for(0, workers, 1, [&](int64_t, int64_t) { worker(queue); });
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

// out <- LayerNorm_2(residual + GELU(LayerNorm_1(x))) for one row of D values, the residual edge update
// (x is the update product with its bias); x is overwritten, and out may be x or residual (each is read
// in full before out is written).
inline void edge_update_row(float* x, const float* residual, const float* w1, const float* b1, float e1,
                            const float* w2, const float* b2, float e2, int64_t D, float* out) {
  float mean, rstd;
  row_moments(x, D, e1, mean, rstd);
  for (int64_t c = 0; c < D; ++c) x[c] = residual[c] + gelu((x[c] - mean) * rstd * w1[c] + b1[c]);
  row_moments(x, D, e2, mean, rstd);
  for (int64_t c = 0; c < D; ++c) out[c] = (x[c] - mean) * rstd * w2[c] + b2[c];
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

// Register-tiled product for the kernels' cache-sized blocks (a query row's pairs, a map
// element's points, a sequence's steps): C [M, n] = A [M, K] B [K, n], with B the transposed weight
// (row-major, n contiguous). Each tile keeps kTileRows x kTileVectors vectors of C in registers over the
// whole K loop (one B load serves kTileRows rows; one broadcast of A serves kTileVectors vectors): a
// query row's 113 x 128 x 128 product runs at ~85 % of the FMA peak from L1/L2, where a library call
// per block would spend more on its set-up and weight packing than on the arithmetic.
#if defined(__AVX512F__)
constexpr int kTileRows = 6, kTileVectors = 4;  // 24 of the 32 vector registers hold C
#else
constexpr int kTileRows = 3, kTileVectors = 2;  // 16-lane vectors are two registers each on AVX2 / NEON
#endif

template <int R, int V>
inline void product_tile(const float* a, int64_t lda, const float* b, int64_t ldb, int64_t K, const float* bias,
                         float* c, int64_t ldc) {
  lanes_t acc[R][V];
#pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
#pragma GCC unroll 8
    for (int v = 0; v < V; ++v) acc[r][v] = bias ? load_lanes(bias + v * kLanes) : lanes_t{};
  for (int64_t k = 0; k < K; ++k) {
    lanes_t bv[V];
#pragma GCC unroll 8
    for (int v = 0; v < V; ++v) bv[v] = load_lanes(b + k * ldb + v * kLanes);
#pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      const float ar = a[r * lda + k];
#pragma GCC unroll 8
      for (int v = 0; v < V; ++v) acc[r][v] += ar * bv[v];
    }
  }
#pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
#pragma GCC unroll 8
    for (int v = 0; v < V; ++v) *reinterpret_cast<lanes_t*>(c + r * ldc + v * kLanes) = acc[r][v];
}

// The last rows % kTileRows rows of a block, as one tile of exactly that many rows.
template <int V, int R = kTileRows - 1>
inline void product_tail(int64_t rows, const float* a, int64_t lda, const float* b, int64_t ldb, int64_t K,
                         const float* bias, float* c, int64_t ldc) {
  if constexpr (R > 0) {
    if (rows == R)
      product_tile<R, V>(a, lda, b, ldb, K, bias, c, ldc);
    else
      product_tail<V, R - 1>(rows, a, lda, b, ldb, K, bias, c, ldc);
  }
}

// Rows [0, rows) of C's V-vector column panel at `col`; A's rows lda floats apart.
template <int V>
inline void product_panel(const float* a, int64_t lda, int64_t rows, int64_t K, const float* b, int64_t n,
                          const float* bias, int64_t col, float* c) {
  const float* panel_bias = bias ? bias + col : nullptr;
  int64_t m = 0;
  for (; m + kTileRows <= rows; m += kTileRows)
    product_tile<kTileRows, V>(a + m * lda, lda, b + col, n, K, panel_bias, c + m * n + col, n);
  product_tail<V>(rows - m, a + m * lda, lda, b + col, n, K, panel_bias, c + m * n + col, n);
}

// C [M, n] = A [M, K] B [K, n] (+ bias [n] when given), B the transposed weight, A's rows lda floats
// apart (the first K of each are read): blocks of kBlockRows rows, so that a block of A stays in L1
// while every column panel (kTileVectors vectors, then single vectors, then a scalar tail) passes over
// it, with all of B in L2.
constexpr int64_t kBlockRows = 8 * kTileRows;

void row_product(const float* a, int64_t lda, int64_t M, int64_t K, const float* b, int64_t n, const float* bias,
                 float* c) {
  for (int64_t m0 = 0; m0 < M; m0 += kBlockRows) {
    const int64_t rows = std::min(kBlockRows, M - m0);
    const float* block = a + m0 * lda;
    float* out = c + m0 * n;
    int64_t col = 0;
    for (; col + kTileVectors * kLanes <= n; col += kTileVectors * kLanes)
      product_panel<kTileVectors>(block, lda, rows, K, b, n, bias, col, out);
    for (; col + kLanes <= n; col += kLanes) product_panel<1>(block, lda, rows, K, b, n, bias, col, out);
    for (; col < n; ++col)
      for (int64_t m = 0; m < rows; ++m) {
        float sum = bias ? bias[col] : 0.0f;
        for (int64_t k = 0; k < K; ++k) sum += block[m * lda + k] * b[k * n + col];
        out[m * n + col] = sum;
      }
  }
}

// `row_product` over contiguous rows of A.
inline void row_product(const float* a, int64_t M, int64_t K, const float* b, int64_t n, const float* bias,
                        float* c) {
  row_product(a, K, M, K, b, n, bias, c);
}

// A PointNet over map elements, element by element with every intermediate in cache (see
// engine.PointNetWeights for the algebra): g = GELU(LN_1(W_in p + b_in)) per point;
// [h, t] = W_stack g + b_stack, h the first MLP's output and t the second MLP's per-point term; the
// element term W_pool max_p(h) + b_element; out = max_p(W_out GELU(LN_2(t + element term)) + b_out).
// points [E, P, C] (invalid points already filled with valid ones); the weights transposed: w_in_t
// [C, H1], w_stack_t [H1, 2 H2], w_pool_t [H2, H2], w_out_t [H2, n]; biases and norm parameters to
// match -> [E, n].
at::Tensor pointnet_pool(const at::Tensor& points, const at::Tensor& w_in_t, const at::Tensor& b_in,
                         const at::Tensor& norm1_weight, const at::Tensor& norm1_bias, double eps1,
                         const at::Tensor& w_stack_t, const at::Tensor& b_stack, const at::Tensor& w_pool_t,
                         const at::Tensor& b_element, const at::Tensor& norm2_weight, const at::Tensor& norm2_bias,
                         double eps2, const at::Tensor& w_out_t, const at::Tensor& b_out) {
  for (auto [t, name] : {std::pair{points, "points"}, {w_in_t, "w_in_t"}, {b_in, "b_in"},
                         {norm1_weight, "norm1_weight"}, {norm1_bias, "norm1_bias"}, {w_stack_t, "w_stack_t"},
                         {b_stack, "b_stack"}, {w_pool_t, "w_pool_t"}, {b_element, "b_element"},
                         {norm2_weight, "norm2_weight"}, {norm2_bias, "norm2_bias"}, {w_out_t, "w_out_t"},
                         {b_out, "b_out"}})
    check_float_cpu_contiguous(t, name);
  TORCH_CHECK(points.dim() == 3, "points must be [E, P, C]");
  const int64_t E = points.size(0), P = points.size(1), C = points.size(2);
  TORCH_CHECK(w_in_t.dim() == 2 && w_in_t.size(0) == C, "w_in_t must be [C, H1]");
  const int64_t H1 = w_in_t.size(1);
  TORCH_CHECK(w_stack_t.dim() == 2 && w_stack_t.size(0) == H1 && w_stack_t.size(1) % 2 == 0,
              "w_stack_t must be [H1, 2 H2]");
  const int64_t H2 = w_stack_t.size(1) / 2;
  TORCH_CHECK(w_pool_t.dim() == 2 && w_pool_t.size(0) == H2 && w_pool_t.size(1) == H2, "w_pool_t must be [H2, H2]");
  TORCH_CHECK(w_out_t.dim() == 2 && w_out_t.size(0) == H2, "w_out_t must be [H2, n]");
  const int64_t n = w_out_t.size(1);
  TORCH_CHECK(b_in.numel() == H1 && norm1_weight.numel() == H1 && norm1_bias.numel() == H1 &&
                  b_stack.numel() == 2 * H2 && b_element.numel() == H2 && norm2_weight.numel() == H2 &&
                  norm2_bias.numel() == H2 && b_out.numel() == n,
              "biases and norm parameters must match their layers");
  at::Tensor out = at::empty({E, n}, points.options());
  const float *pp = points.data_ptr<float>(), *pin = w_in_t.data_ptr<float>(), *pstack = w_stack_t.data_ptr<float>();
  const float *ppool = w_pool_t.data_ptr<float>(), *pout = w_out_t.data_ptr<float>();
  const float *bin = b_in.data_ptr<float>(), *bstack = b_stack.data_ptr<float>(), *belem = b_element.data_ptr<float>();
  const float *bout = b_out.data_ptr<float>(), *w1 = norm1_weight.data_ptr<float>(), *b1 = norm1_bias.data_ptr<float>();
  const float *w2 = norm2_weight.data_ptr<float>(), *b2 = norm2_bias.data_ptr<float>();
  const float e1 = static_cast<float>(eps1), e2 = static_cast<float>(eps2);
  float* po = out.data_ptr<float>();
  parallel_chunks(E, 4, [&](ChunkQueue& queue) {
    std::vector<float> g(P * H1), ht(P * 2 * H2), pooled(H2), element(H2), y(P * n);
    for (int64_t begin, end; queue.take(begin, end);)
      for (int64_t el = begin; el < end; ++el) {
        row_product(pp + el * P * C, P, C, pin, H1, bin, g.data());
        for (int64_t p = 0; p < P; ++p) add_layer_norm_gelu_row(g.data() + p * H1, nullptr, nullptr, w1, b1, H1, e1);
        row_product(g.data(), P, H1, pstack, 2 * H2, bstack, ht.data());
        std::copy(ht.begin(), ht.begin() + H2, pooled.begin());
        for (int64_t p = 1; p < P; ++p)
          for (int64_t c = 0; c < H2; ++c) pooled[c] = std::max(pooled[c], ht[p * 2 * H2 + c]);
        row_product(pooled.data(), 1, H2, ppool, H2, belem, element.data());
        for (int64_t p = 0; p < P; ++p)
          add_layer_norm_gelu_row(ht.data() + p * 2 * H2 + H2, element.data(), nullptr, w2, b2, H2, e2);
        row_product(ht.data() + H2, 2 * H2, P, H2, pout, n, bout, y.data());  // the per-point terms in place
        float* o = po + el * n;
        std::copy(y.begin(), y.begin() + n, o);
        for (int64_t p = 1; p < P; ++p)
          for (int64_t c = 0; c < n; ++c) o[c] = std::max(o[c], y[p * n + c]);
      }
  });
  return out;
}

// y = x W^T + b (then GELU when apply_gelu) for a few rows (the decoder's mode queries, a row block of
// tokens): each output is a dot product of an input row with a weight row, eight weight rows at a time
// (`head_scores`, two input rows per pass), so every weight row streams from memory once, in order,
// and is then read from L1 for the remaining rows. The products over few rows are bound by reading the
// weights, which a GEMM library first copies into its own packed layout. x [..., K]; weight [n, K]
// with K a multiple of 16 and n of 8; bias [n] or none -> [..., n].
at::Tensor few_rows_linear(const at::Tensor& x, const at::Tensor& weight, const std::optional<at::Tensor>& bias,
                           bool apply_gelu) {
  for (auto [t, name] : {std::pair{x, "x"}, {weight, "weight"}}) check_float_cpu_contiguous(t, name);
  TORCH_CHECK(x.dim() >= 1 && weight.dim() == 2 && weight.size(1) == x.size(-1),
              "weight must be [out, in] with in = x.size(-1)");
  const int64_t K = weight.size(1), n = weight.size(0), M = K ? x.numel() / K : 0;
  TORCH_CHECK(K % kLanes == 0 && n % kHeads == 0, "few_rows_linear needs in % 16 == 0 and out % 8 == 0");
  if (bias) {
    check_float_cpu_contiguous(*bias, "bias");
    TORCH_CHECK(bias->numel() == n, "bias must have one value per output");
  }
  std::vector<int64_t> shape(x.sizes().begin(), x.sizes().end());
  shape.back() = n;
  at::Tensor out = at::empty(shape, x.options());
  const float *px = x.data_ptr<float>(), *pw = weight.data_ptr<float>();
  const float* pb = bias ? bias->data_ptr<float>() : nullptr;
  float* po = out.data_ptr<float>();
  // Thread only when each thread streams at least 64 KB of weights: waking a worker costs more below.
  const int64_t grain = std::max<int64_t>(1, (64 * 1024 / 4) / (kHeads * K));
  at::parallel_for(0, n / kHeads, grain, [&](int64_t begin, int64_t end) {
    for (int64_t g = begin; g < end; ++g) {
      const float* w = pw + g * kHeads * K;
      for (int64_t m = 0; m < M; m += 2) {
        const int64_t second = m + 1 < M ? m + 1 : m;
        heads_t s0, s1;
        head_scores(w, px + m * K, px + second * K, K, s0, s1);
        for (int h = 0; h < kHeads; ++h) {
          const int64_t col = g * kHeads + h;
          float v0 = s0[h] + (pb ? pb[col] : 0.0f), v1 = s1[h] + (pb ? pb[col] : 0.0f);
          if (apply_gelu) {
            v0 = gelu(v0);
            v1 = gelu(v1);
          }
          po[m * n + col] = v0;
          po[second * n + col] = v1;
        }
      }
    }
  });
  return out;
}

// A LayerNorm's parameters over rows of `size` values.
struct LayerNormParams {
  const float* weight;
  const float* bias;
  float eps;
};

LayerNormParams layer_norm_params(const at::Tensor& weight, const at::Tensor& bias, double eps, int64_t size,
                                  const char* name) {
  for (auto [t, part] : {std::pair{weight, "weight"}, {bias, "bias"}}) {
    check_float_cpu_contiguous(t, name);
    TORCH_CHECK(t.numel() == size, name, "'s ", part, " must have ", size, " elements");
  }
  return {weight.data_ptr<float>(), bias.data_ptr<float>(), static_cast<float>(eps)};
}

// The residual edge update e <- LN_edge(e + GELU(LN_update(W_u m + b_u))): W_u transposed [D, E], b_u [E].
struct EdgeUpdate {
  const float* weight_t;
  const float* bias;
  LayerNormParams update_norm;
  LayerNormParams edge_norm;
};

// The edge MLP e = W_2 GELU(W_1 r + b_1) + b_2 applied to the edge inputs r [B, rows, N, C]: W_1
// transposed [C, H], W_2 transposed [H, E].
struct EdgeEmbedding {
  const float* input;
  int64_t in_features;
  int64_t hidden;
  const float* weight1_t;
  const float* bias1;
  const float* weight2_t;
  const float* bias2;
};

std::optional<EdgeUpdate> edge_update_params(
    const std::optional<at::Tensor>& weight_t, const std::optional<at::Tensor>& bias,
    const std::optional<at::Tensor>& update_norm_weight, const std::optional<at::Tensor>& update_norm_bias,
    double update_eps, const std::optional<at::Tensor>& edge_norm_weight,
    const std::optional<at::Tensor>& edge_norm_bias, double edge_eps, int64_t D, int64_t E) {
  const int present = weight_t.has_value() + bias.has_value() + update_norm_weight.has_value() +
                      update_norm_bias.has_value() + edge_norm_weight.has_value() + edge_norm_bias.has_value();
  TORCH_CHECK(present == 0 || present == 6, "the edge update needs all of its weight, bias and norm parameters");
  if (!present) return std::nullopt;
  check_float_cpu_contiguous(*weight_t, "update_weight_t");
  TORCH_CHECK(weight_t->dim() == 2 && weight_t->size(0) == D && weight_t->size(1) == E,
              "update_weight_t must be [D, E]");
  check_float_cpu_contiguous(*bias, "update_bias");
  TORCH_CHECK(bias->numel() == E, "update_bias must have E elements");
  return EdgeUpdate{weight_t->data_ptr<float>(), bias->data_ptr<float>(),
                    layer_norm_params(*update_norm_weight, *update_norm_bias, update_eps, E, "update_norm"),
                    layer_norm_params(*edge_norm_weight, *edge_norm_bias, edge_eps, E, "edge_norm")};
}

std::optional<EdgeEmbedding> edge_embedding_params(
    const std::optional<at::Tensor>& input, const std::optional<at::Tensor>& weight1_t,
    const std::optional<at::Tensor>& bias1, const std::optional<at::Tensor>& weight2_t,
    const std::optional<at::Tensor>& bias2, int64_t Bt, int64_t R, int64_t N, int64_t E) {
  const int weights = weight1_t.has_value() + bias1.has_value() + weight2_t.has_value() + bias2.has_value();
  TORCH_CHECK(weights == (input.has_value() ? 4 : 0), "embedding the edges needs both layers' weights and biases");
  if (!input.has_value()) return std::nullopt;
  for (auto [t, name] : {std::pair{*input, "edge_input"}, {*weight1_t, "embed_weight1_t"}, {*bias1, "embed_bias1"},
                         {*weight2_t, "embed_weight2_t"}, {*bias2, "embed_bias2"}})
    check_float_cpu_contiguous(t, name);
  TORCH_CHECK(input->dim() == 4 && input->size(0) == Bt && input->size(1) == R && input->size(2) == N,
              "edge_input must be [B, rows, keys, C]");
  const int64_t in_features = input->size(3);
  TORCH_CHECK(weight1_t->dim() == 2 && weight1_t->size(0) == in_features, "embed_weight1_t must be [C, H]");
  const int64_t hidden = weight1_t->size(1);
  TORCH_CHECK(weight2_t->dim() == 2 && weight2_t->size(0) == hidden && weight2_t->size(1) == E,
              "embed_weight2_t must be [H, E]");
  TORCH_CHECK(bias1->numel() == hidden && bias2->numel() == E, "the embedding biases must match its layers");
  return EdgeEmbedding{input->data_ptr<float>(), in_features, hidden, weight1_t->data_ptr<float>(),
                       bias1->data_ptr<float>(), weight2_t->data_ptr<float>(), bias2->data_ptr<float>()};
}

// One relative layer's pair work, query row by query row, so that nothing of pair size leaves the cache
// except the edges themselves: for row i, the memories m_ij = GELU(LayerNorm(W_e e_ij + key_term_j +
// query_term_i)) (W_e e_ij by `row_product` into a per-thread buffer), the attention of q_mem_i over them
// (context, weight sums), and with an `update`, the residual edge update written over the edges in
// place. With an `embedding` the layer first computes each row's edges from their inputs itself, into
// `edge` (the first layer: the edges then reach the memory product from the cache instead of from memory).
// edge [Bt, R, N, E]; memory_weight_t [E, D] (W_e transposed); key_term [Bt, N, D]; query_term [Bt, R, D]
// (with W_e's bias); q_mem [Bt, R, H, D]; key_valid [Bt, N].
std::tuple<at::Tensor, at::Tensor> relative_rows(at::Tensor& edge, const at::Tensor& memory_weight_t,
                                                 const LayerNormParams& memory_norm, const at::Tensor& key_term,
                                                 const at::Tensor& query_term, const at::Tensor& q_mem,
                                                 const at::Tensor& key_valid, const std::optional<EdgeUpdate>& update,
                                                 const std::optional<EdgeEmbedding>& embedding) {
  const int64_t Bt = edge.size(0), R = edge.size(1), N = edge.size(2), E = edge.size(3);
  const int64_t D = memory_weight_t.size(1), H = q_mem.size(2);
  at::Tensor context = at::empty({Bt, R, H, D}, edge.options());
  at::Tensor weight_sum = at::empty({Bt, R, H, 1}, edge.options());
  float* pe = edge.data_ptr<float>();
  const float *pm = memory_weight_t.data_ptr<float>(), *pk = key_term.data_ptr<float>();
  const float *pq = query_term.data_ptr<float>(), *pqm = q_mem.data_ptr<float>();
  const bool* pv = key_valid.data_ptr<bool>();
  float *pc = context.data_ptr<float>(), *ps = weight_sum.data_ptr<float>();
  const bool eight_heads = H == kHeads && D % kContextChannels == 0;
  const bool embed = embedding.has_value();
  parallel_chunks(Bt * R, 4, [&](ChunkQueue& queue) {
    std::vector<float> memory(N * D), updated(update ? N * E : 0), hidden(embed ? N * embedding->hidden : 0);
    std::vector<float> scratch(eight_heads ? 0 : N * H + 2 * H);
    std::vector<heads_t> head_weights(eight_heads ? N : 0);
    std::vector<int64_t> keys(eight_heads ? N : 0);
    for (int64_t begin, end; queue.take(begin, end);)
      for (int64_t row = begin; row < end; ++row) {
        const int64_t b = row / R;
        float* edges = pe + row * N * E;
        float* mem = memory.data();
        if (embed) {  // the row's edges from their inputs, by the edge MLP, straight into the cache
          const EdgeEmbedding& m = *embedding;
          row_product(m.input + row * N * m.in_features, N, m.in_features, m.weight1_t, m.hidden, m.bias1,
                      hidden.data());
          for (float& v : hidden) v = gelu(v);
          row_product(hidden.data(), N, m.hidden, m.weight2_t, E, m.bias2, edges);
        }
        row_product(edges, N, E, pm, D, nullptr, mem);
        // While the memories are normalised, ask for the next row's edges (into L2): the product reads
        // its input in a pattern the hardware prefetcher follows only partly (7 % faster per block).
        const char* next = reinterpret_cast<const char*>(edges + N * E);
        const int64_t next_bytes = row + 1 < end && !embed ? N * E * static_cast<int64_t>(sizeof(float)) : 0;
        const int64_t per_key = (next_bytes + N - 1) / N;
        for (int64_t n = 0; n < N; ++n) {
          for (int64_t offset = n * per_key; offset < std::min((n + 1) * per_key, next_bytes); offset += 64)
            __builtin_prefetch(next + offset, 0, 2);
          add_layer_norm_gelu_row(mem + n * D, pk + (b * N + n) * D, pq + row * D, memory_norm.weight,
                                  memory_norm.bias, D, memory_norm.eps);
        }
        if (eight_heads)
          attend_row_8_heads(mem, pqm + row * H * D, pv + b * N, N, D, head_weights.data(), keys.data(),
                             pc + row * H * D, ps + row * H);
        else
          attend_row(mem, pqm + row * H * D, pv + b * N, N, D, H, scratch.data(), scratch.data() + N * H,
                     scratch.data() + N * H + H, pc + row * H * D, ps + row * H);
        if (!update) continue;
        const EdgeUpdate& u = *update;
        row_product(mem, N, D, u.weight_t, E, u.bias, updated.data());
        for (int64_t n = 0; n < N; ++n)
          edge_update_row(updated.data() + n * E, edges + n * E, u.update_norm.weight, u.update_norm.bias,
                          u.update_norm.eps, u.edge_norm.weight, u.edge_norm.bias, u.edge_norm.eps, E,
                          edges + n * E);
      }
  });
  return {context, weight_sum};
}

// The op: checks the tensors and groups them (`LayerNormParams`, `EdgeUpdate`, `EdgeEmbedding`) for
// `relative_rows`. Called by keyword (polaris_planner.kernels.engine); the update and embedding
// arguments default to none (the last layer has no update, only the first embeds).
std::tuple<at::Tensor, at::Tensor> relative_layer_rows_(
    at::Tensor& edge, const at::Tensor& memory_weight_t, const at::Tensor& key_term, const at::Tensor& query_term,
    const at::Tensor& memory_norm_weight, const at::Tensor& memory_norm_bias, double memory_eps,
    const at::Tensor& q_mem, const at::Tensor& key_valid, const std::optional<at::Tensor>& update_weight_t,
    const std::optional<at::Tensor>& update_bias, const std::optional<at::Tensor>& update_norm_weight,
    const std::optional<at::Tensor>& update_norm_bias, double update_eps,
    const std::optional<at::Tensor>& edge_norm_weight, const std::optional<at::Tensor>& edge_norm_bias,
    double edge_eps, const std::optional<at::Tensor>& edge_input, const std::optional<at::Tensor>& embed_weight1_t,
    const std::optional<at::Tensor>& embed_bias1, const std::optional<at::Tensor>& embed_weight2_t,
    const std::optional<at::Tensor>& embed_bias2) {
  for (auto [t, name] : {std::pair{edge, "edge"}, {memory_weight_t, "memory_weight_t"}, {q_mem, "q_mem"},
                         {key_term, "key_term"}, {query_term, "query_term"}})
    check_float_cpu_contiguous(t, name);
  TORCH_CHECK(edge.dim() == 4, "edge must be [B, rows, keys, E]");
  const int64_t Bt = edge.size(0), R = edge.size(1), N = edge.size(2), E = edge.size(3);
  TORCH_CHECK(memory_weight_t.dim() == 2 && memory_weight_t.size(0) == E, "memory_weight_t must be [E, D]");
  const int64_t D = memory_weight_t.size(1);
  TORCH_CHECK(key_term.dim() == 3 && key_term.size(0) == Bt && key_term.size(1) == N && key_term.size(2) == D,
              "key_term must be [B, keys, D]");
  TORCH_CHECK(query_term.dim() == 3 && query_term.size(0) == Bt && query_term.size(1) == R &&
                  query_term.size(2) == D,
              "query_term must be [B, rows, D]");
  TORCH_CHECK(q_mem.dim() == 4 && q_mem.size(0) == Bt && q_mem.size(1) == R && q_mem.size(3) == D,
              "q_mem must be [B, rows, heads, D]");
  check_bool_mask(key_valid, Bt, N, "key_valid must be a contiguous bool [B, keys] CPU tensor");
  const LayerNormParams memory_norm =
      layer_norm_params(memory_norm_weight, memory_norm_bias, memory_eps, D, "memory_norm");
  const auto update = edge_update_params(update_weight_t, update_bias, update_norm_weight, update_norm_bias,
                                         update_eps, edge_norm_weight, edge_norm_bias, edge_eps, D, E);
  const auto embedding =
      edge_embedding_params(edge_input, embed_weight1_t, embed_bias1, embed_weight2_t, embed_bias2, Bt, R, N, E);
  return relative_rows(edge, memory_weight_t, memory_norm, key_term, query_term, q_mem, key_valid, update, embedding);
}

// A whole Mamba mixer for inference, one sequence at a time with every intermediate in cache (so no
// [L, B, 2d] tensor and no transposes exist): in_proj, the causal depthwise convolution + SiLU of each
// scan direction (direction 1 on the time-reversed sequence; invalid steps contribute nothing),
// x_proj, dt_proj and softplus (delta 0 at invalid steps: the state passes through unchanged), the
// selective scan with the D skip (the directions added in original time), the SiLU(z) gate, 0 at
// invalid steps, and out_proj, for every step or only at steps[b]. The products run in `row_product`.
// hidden [B, L, m]; valid [B, L] bool; steps [B] long or none; the weights transposed: in_weight_t
// [m, 2d], x_weight_t [K, d, >= R + 2N] (columns past R + 2N are ignored: padding them to a multiple of
// 16 keeps its product off the scalar tail), dt_weight_t [K, R, d], out_weight_t [d, m]; conv_taps [K, W, d]
// (tap-major); conv_bias, dt_bias, D [K, d]; A [K, N, d] (= -exp(A_log), transposed); in_bias [2d]
// and out_bias [m] or none -> [B, L, m], or [B, m] with steps.
at::Tensor mamba_mixer(const at::Tensor& hidden, const at::Tensor& valid, const std::optional<at::Tensor>& steps,
                       const at::Tensor& in_weight_t, const std::optional<at::Tensor>& in_bias,
                       const at::Tensor& conv_taps, const at::Tensor& conv_bias, const at::Tensor& x_weight_t,
                       int64_t dt_rank, const at::Tensor& dt_weight_t, const at::Tensor& dt_bias, const at::Tensor& A,
                       const at::Tensor& D, const at::Tensor& out_weight_t,
                       const std::optional<at::Tensor>& out_bias) {
  for (auto [t, name] : {std::pair{hidden, "hidden"}, {in_weight_t, "in_weight_t"}, {conv_taps, "conv_taps"},
                         {conv_bias, "conv_bias"}, {x_weight_t, "x_weight_t"}, {dt_weight_t, "dt_weight_t"},
                         {dt_bias, "dt_bias"}, {A, "A"}, {D, "D"}, {out_weight_t, "out_weight_t"}})
    check_float_cpu_contiguous(t, name);
  TORCH_CHECK(hidden.dim() == 3, "hidden must be [B, L, d_model]");
  const int64_t B = hidden.size(0), L = hidden.size(1), m = hidden.size(2);
  check_bool_mask(valid, B, L, "valid must be a contiguous bool [B, L] CPU tensor");
  TORCH_CHECK(in_weight_t.dim() == 2 && in_weight_t.size(0) == m && in_weight_t.size(1) % 2 == 0,
              "in_weight_t must be [d_model, 2 d_inner]");
  const int64_t d = in_weight_t.size(1) / 2;
  TORCH_CHECK(conv_taps.dim() == 3 && (conv_taps.size(0) == 1 || conv_taps.size(0) == 2) && conv_taps.size(2) == d,
              "conv_taps must be [K, W, d_inner] with K = 1 or 2");
  const int64_t K = conv_taps.size(0), W = conv_taps.size(1);
  TORCH_CHECK(x_weight_t.dim() == 3 && x_weight_t.size(0) == K && x_weight_t.size(1) == d,
              "x_weight_t must be [K, d_inner, >= R + 2N]");
  TORCH_CHECK(A.dim() == 3 && A.size(0) == K && A.size(2) == d, "A must be [K, N, d_inner]");
  const int64_t N = A.size(1), width = x_weight_t.size(2), R = dt_rank;
  TORCH_CHECK(R >= 1 && R + 2 * N <= width, "x_weight_t must have at least dt_rank + 2N columns");
  TORCH_CHECK(dt_weight_t.dim() == 3 && dt_weight_t.size(0) == K && dt_weight_t.size(1) == R &&
                  dt_weight_t.size(2) == d,
              "dt_weight_t must be [K, R, d_inner]");
  for (auto [t, name] : {std::pair{conv_bias, "conv_bias"}, {dt_bias, "dt_bias"}, {D, "D"}})
    TORCH_CHECK(t.dim() == 2 && t.size(0) == K && t.size(1) == d, name, " must be [K, d_inner]");
  TORCH_CHECK(out_weight_t.dim() == 2 && out_weight_t.size(0) == d, "out_weight_t must be [d_inner, d_model]");
  const int64_t n_out = out_weight_t.size(1);
  if (in_bias) {
    check_float_cpu_contiguous(*in_bias, "in_bias");
    TORCH_CHECK(in_bias->numel() == 2 * d, "in_bias must have 2 d_inner elements");
  }
  if (out_bias) {
    check_float_cpu_contiguous(*out_bias, "out_bias");
    TORCH_CHECK(out_bias->numel() == n_out, "out_bias must have d_model elements");
  }
  const int64_t* pst = nullptr;
  if (steps) {
    TORCH_CHECK(steps->device().is_cpu() && steps->scalar_type() == at::kLong && steps->is_contiguous() &&
                    steps->dim() == 1 && steps->size(0) == B,
                "steps must be a contiguous long [B] CPU tensor");
    pst = steps->data_ptr<int64_t>();
    for (int64_t b = 0; b < B; ++b) TORCH_CHECK(pst[b] >= 0 && pst[b] < L, "steps must lie in [0, L)");
  }
  at::Tensor out = steps ? at::empty({B, n_out}, hidden.options()) : at::empty({B, L, n_out}, hidden.options());
  const float *ph = hidden.data_ptr<float>(), *pin = in_weight_t.data_ptr<float>();
  const float* pinb = in_bias ? in_bias->data_ptr<float>() : nullptr;
  const float *ptaps = conv_taps.data_ptr<float>(), *pcb = conv_bias.data_ptr<float>();
  const float *pxw = x_weight_t.data_ptr<float>(), *pdw = dt_weight_t.data_ptr<float>();
  const float* pdb = dt_bias.data_ptr<float>();
  const float *pA = A.data_ptr<float>(), *pD = D.data_ptr<float>(), *pow_ = out_weight_t.data_ptr<float>();
  const float* pob = out_bias ? out_bias->data_ptr<float>() : nullptr;
  const bool* pv = valid.data_ptr<bool>();
  float* po = out.data_ptr<float>();
  parallel_chunks(B, 2, [&](ChunkQueue& queue) {
    std::vector<float> xz(L * 2 * d), u(L * d), x_dbl(L * width), dt(L * d), y(L * d);
    std::vector<float> state(N * d);
    std::vector<float> delta(d), dx(d), step_out(d);
    for (int64_t begin, end; queue.take(begin, end);)
      for (int64_t b = begin; b < end; ++b) {
        const bool* vb = pv + b * L;
        row_product(ph + b * L * m, L, m, pin, 2 * d, pinb, xz.data());
        std::fill(y.begin(), y.end(), 0.0f);
        for (int64_t k = 0; k < K; ++k) {
          const float *taps = ptaps + k * W * d, *cb = pcb + k * d;
          for (int64_t t = 0; t < L; ++t) {  // t: the direction's own time
            float* ut = u.data() + t * d;
            std::copy(cb, cb + d, ut);
            for (int64_t i = 0; i < W; ++i) {
              const int64_t s = t - (W - 1) + i;
              if (s < 0) continue;
              const int64_t step = k == 0 ? s : L - 1 - s;
              if (!vb[step]) continue;
              const float *xs = xz.data() + step * 2 * d, *w = taps + i * d;
              for (int64_t c = 0; c < d; ++c) ut[c] += w[c] * xs[c];
            }
            for (int64_t c = 0; c < d; ++c) ut[c] = silu(ut[c]);
          }
          row_product(u.data(), L, d, pxw + k * d * width, width, nullptr, x_dbl.data());
          // dt from x_dbl's first R columns, read in place
          row_product(x_dbl.data(), width, L, R, pdw + k * R * d, d, pdb + k * d, dt.data());
          std::fill(state.begin(), state.end(), 0.0f);
          const float *Ak = pA + k * N * d, *Dk = pD + k * d;
          for (int64_t t = 0; t < L; ++t) {
            const int64_t step = k == 0 ? t : L - 1 - t;
            const float *ut = u.data() + t * d, *dtt = dt.data() + t * d;
            const float* Bt = x_dbl.data() + t * width + R;
            const float* Ct = Bt + N;
            if (vb[step]) {
              for (int64_t c = 0; c < d; ++c) {
                const float raw = dtt[c];
                delta[c] = raw > 20.0f ? raw : log1pf(exp_poly(raw));  // torch's softplus (threshold 20)
              }
            } else {
              std::fill(delta.begin(), delta.end(), 0.0f);
            }
            for (int64_t c = 0; c < d; ++c) {
              dx[c] = delta[c] * ut[c];
              step_out[c] = Dk[c] * ut[c];
            }
            for (int64_t n = 0; n < N; ++n) {
              const float bn = Bt[n], cn = Ct[n];
              const float* An = Ak + n * d;
              float* h = state.data() + n * d;
              for (int64_t c = 0; c < d; ++c) {
                h[c] = exp_poly(delta[c] * An[c]) * h[c] + dx[c] * bn;
                step_out[c] += cn * h[c];
              }
            }
            float* yt = y.data() + step * d;
            for (int64_t c = 0; c < d; ++c) yt[c] += step_out[c];
          }
        }
        for (int64_t t = 0; t < L; ++t) {
          float* yt = y.data() + t * d;
          if (!vb[t]) {
            std::fill(yt, yt + d, 0.0f);
            continue;
          }
          const float* z = xz.data() + t * 2 * d + d;
          for (int64_t c = 0; c < d; ++c) yt[c] *= silu(z[c]);
        }
        if (pst)
          row_product(y.data() + pst[b] * d, 1, d, pow_, n_out, pob, po + b * n_out);
        else
          row_product(y.data(), L, d, pow_, n_out, pob, po + b * L * n_out);
      }
  });
  return out;
}

}  // namespace

TORCH_LIBRARY(polaris_cpu, m) {
  m.def("gelu(Tensor x) -> Tensor", &gelu_tensor);
  m.def("few_rows_linear(Tensor x, Tensor weight, Tensor? bias, bool apply_gelu) -> Tensor", &few_rows_linear);
  m.def("pointnet_pool(Tensor points, Tensor w_in_t, Tensor b_in, Tensor norm1_weight, Tensor norm1_bias, float eps1, "
        "Tensor w_stack_t, Tensor b_stack, Tensor w_pool_t, Tensor b_element, Tensor norm2_weight, Tensor norm2_bias, "
        "float eps2, Tensor w_out_t, Tensor b_out) -> Tensor",
        &pointnet_pool);
  m.def("mamba_mixer(Tensor hidden, Tensor valid, Tensor? steps, Tensor in_weight_t, Tensor? in_bias, "
        "Tensor conv_taps, Tensor conv_bias, Tensor x_weight_t, int dt_rank, Tensor dt_weight_t, Tensor dt_bias, "
        "Tensor A, Tensor D, Tensor out_weight_t, Tensor? out_bias) -> Tensor",
        &mamba_mixer);
  m.def("relative_layer_rows_(Tensor(a!) edge, Tensor memory_weight_t, Tensor key_term, Tensor query_term, "
        "Tensor memory_norm_weight, Tensor memory_norm_bias, float memory_eps, Tensor q_mem, Tensor key_valid, "
        "Tensor? update_weight_t=None, Tensor? update_bias=None, Tensor? update_norm_weight=None, "
        "Tensor? update_norm_bias=None, float update_eps=0.0, Tensor? edge_norm_weight=None, "
        "Tensor? edge_norm_bias=None, float edge_eps=0.0, Tensor? edge_input=None, "
        "Tensor? embed_weight1_t=None, Tensor? embed_bias1=None, Tensor? embed_weight2_t=None, "
        "Tensor? embed_bias2=None) -> (Tensor, Tensor)",
        &relative_layer_rows_);
}
