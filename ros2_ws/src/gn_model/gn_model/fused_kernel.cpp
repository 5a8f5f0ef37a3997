// The two-block graph network of gn_model.networks.GraphNetwork, inference only, in one pass per
// tile of graphs (see gn_model/fused.py for the weights this receives and what they mean).
//
// Why: at the planner's batch (1000 graphs per call) every per-edge activation of the torch path is
// a few MB, so the GN is bound by memory traffic, not arithmetic (docs/notes/issue-10.md). Here a
// tile of T graphs goes through the whole network with every intermediate in a per-thread scratch
// buffer of a few hundred kB (L2-resident), by small register-blocked GEMMs written with GCC/Clang
// vector extensions (portable: AVX2 / AVX-512 / NEON, whatever -march gives).
//
// Layout inside a tile: entity-major rows, row = entity * T + t (entity = node, edge or joint;
// t = graph in the tile); every weight arrives transposed, [K, C] row-major, its widths padded
// with zeros to a multiple of 8.

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <thread>
#include <vector>

namespace {

typedef float v8 __attribute__((vector_size(32)));
typedef float v8u __attribute__((vector_size(32), aligned(4), may_alias));

inline v8 load8(const float* p) { return *reinterpret_cast<const v8u*>(p); }
inline void store8(float* p, v8 v) { *reinterpret_cast<v8u*>(p) = v; }
inline v8 relu8(v8 v) {
  const v8 zero = {};
  return v > zero ? v : zero;
}

// c[R, 8V] (+)= a[R, K] (row stride lda) @ w[K, 8V] (row stride ldw); accumulators in registers.
template <int R, int V>
inline void micro(const float* a, int64_t lda, int64_t depth, const float* w, int64_t ldw, float* c,
                  int64_t ldc, bool accumulate) {
  v8 acc[R][V];
#pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
#pragma GCC unroll 2
    for (int v = 0; v < V; ++v) acc[r][v] = accumulate ? load8(c + r * ldc + 8 * v) : v8{};
  for (int64_t k = 0; k < depth; ++k) {
    v8 wk[V];
#pragma GCC unroll 2
    for (int v = 0; v < V; ++v) wk[v] = load8(w + k * ldw + 8 * v);
#pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      const float s = a[r * lda + k];
#pragma GCC unroll 2
      for (int v = 0; v < V; ++v) acc[r][v] += wk[v] * s;
    }
  }
#pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
#pragma GCC unroll 2
    for (int v = 0; v < V; ++v) store8(c + r * ldc + 8 * v, acc[r][v]);
}

template <int V>
inline void rows_block(int64_t rows, const float* a, int64_t lda, int64_t depth, const float* w, int64_t ldw,
                       float* c, int64_t ldc, bool accumulate) {
  int64_t r = 0;
  for (; r + 6 <= rows; r += 6) micro<6, V>(a + r * lda, lda, depth, w, ldw, c + r * ldc, ldc, accumulate);
  const float* ar = a + r * lda;
  float* cr = c + r * ldc;
  switch (rows - r) {
    case 5: micro<5, V>(ar, lda, depth, w, ldw, cr, ldc, accumulate); break;
    case 4: micro<4, V>(ar, lda, depth, w, ldw, cr, ldc, accumulate); break;
    case 3: micro<3, V>(ar, lda, depth, w, ldw, cr, ldc, accumulate); break;
    case 2: micro<2, V>(ar, lda, depth, w, ldw, cr, ldc, accumulate); break;
    case 1: micro<1, V>(ar, lda, depth, w, ldw, cr, ldc, accumulate); break;
    default: break;
  }
}

// c[M, C] (+)= a[M, K] @ w[K, C]; C a multiple of 8, w row stride C, c row stride ldc.
void gemm(int64_t rows, int64_t depth, int64_t cols, const float* a, int64_t lda, const float* w, float* c,
          int64_t ldc, bool accumulate) {
  int64_t col = 0;
  for (; col + 16 <= cols; col += 16) rows_block<2>(rows, a, lda, depth, w + col, cols, c + col, ldc, accumulate);
  if (col < cols) rows_block<1>(rows, a, lda, depth, w + col, cols, c + col, ldc, accumulate);
}

// Indices into the dims array (must match gn_model/fused.py).
enum Dim { kNodes, kJoints, kEdges, kHidden, kGlobalHidden, kPerNodeHead, kStateDim, kTile, kDimCount };
// Indices into the weights array (must match gn_model/fused.py).
enum Weight {
  kX1, kQ1, kCe1, kA1, kCn1, kG1, kBg1, kGG, kBgg, kL2, kX2, kEl, kQ2, kCe2, kA2, kCn2,
  kHead, kHeadBias, kJoint, kJointBias, kWeightCount
};

constexpr int64_t kNodeFeatures = 13;  // gn_robot.layout.NODE_FEATURES
constexpr int64_t kJointFeatures = 2;  // gn_robot.layout.JOINT_FEATURES
constexpr int64_t kNodeOut = 16;       // kNodeFeatures padded
constexpr int64_t kJointOut = 8;       // kJointFeatures padded

struct Program {
  int64_t nodes, joints, edges, hidden, global_hidden, per_node_head, state_dim, tile;
  const int64_t* senders;
  const int64_t* receivers;
  const int64_t* edge_joints;
  const float* const* w;
};

// The model's own input and output transforms (gn_model.model.ForwardModel.predict_next), for gn_fused_step:
// features = state with the masked node columns made relative to node 0; inputs = clamp((features - mean) / std);
// next = state + delta_mean + delta_scale * raw delta, node quaternions rescaled to unit norm.
// Indices into its arrays (must match gn_model/fused.py).
enum IoArray { kFeatureMean, kFeatureStd, kActionMean, kActionStd, kDeltaMean, kDeltaScale, kRelativeMask, kIoCount };
enum IoParam { kClip, kRenormalise, kIoParamCount };
constexpr int64_t kQuaternion = 3;  // gn_robot.layout.QUATERNION = 3:7

struct Io {
  const float* const* arrays;  // enum IoArray
  float clip;                  // <= 0: no clamp
  bool renormalise;
};

inline float clamp_input(float value, float clip) {
  return clip > 0 ? std::min(std::max(value, -clip), clip) : value;
}

// relu(sum of the row pointers) into out, `width` floats (a multiple of 8).
inline void add_relu_rows(float* out, const float* const* terms, int count, int64_t width) {
  for (int64_t h = 0; h < width; h += 8) {
    v8 sum = load8(terms[0] + h);
    for (int k = 1; k < count; ++k) sum += load8(terms[k] + h);
    store8(out + h, relu8(sum));
  }
}

struct Scratch {
  std::vector<float> buffer;
  float *x, *p, *nt1, *q, *he1, *agg, *hn, *sums, *gpre, *gg, *nt2, *he2, *node_out, *joint_out;
  explicit Scratch(const Program& pg) {
    const int64_t n = pg.nodes, j = pg.joints, e = pg.edges, h = pg.hidden, t = pg.tile;
    const int64_t sizes[] = {n * t * kNodeFeatures, j * t * 3, n * t * 3 * h, j * t * h, e * t * h, n * t * h,
                             n * t * h, t * 2 * h, t * pg.global_hidden, t * 2 * h,
                             n * t * 3 * h, e * t * h, n * t * kNodeOut, j * t * kJointOut};
    int64_t total = 0;
    for (int64_t s : sizes) total += (s + 15) / 16 * 16;
    buffer.assign(total, 0.0f);
    float* cursor = buffer.data();
    float** slots[] = {&x, &p, &nt1, &q, &he1, &agg, &hn, &sums, &gpre, &gg, &nt2, &he2, &node_out, &joint_out};
    for (int k = 0; k < 14; ++k) {
      *slots[k] = cursor;
      cursor += (sizes[k] + 15) / 16 * 16;
    }
  }
};

// Node features X [N, T, 13] and per-joint (action, angle, velocity) P [J, T, 3] of graphs first ... first + T - 1:
// the network's inputs as given (io null) or the model's transform of the raw state and action.
void load_inputs(const Program& pg, const Io* io, Scratch& s, const float* features, const float* action, int64_t first,
                 int64_t t_len) {
  const int64_t n = pg.nodes, jn = pg.joints, sd = pg.state_dim;
  if (io == nullptr) {
    for (int64_t i = 0; i < n; ++i)
      for (int64_t t = 0; t < t_len; ++t)
        std::memcpy(s.x + (i * t_len + t) * kNodeFeatures, features + (first + t) * sd + i * kNodeFeatures,
                    kNodeFeatures * sizeof(float));
    for (int64_t j = 0; j < jn; ++j)
      for (int64_t t = 0; t < t_len; ++t) {
        float* row = s.p + (j * t_len + t) * 3;
        const float* joint = features + (first + t) * sd + n * kNodeFeatures + j * kJointFeatures;
        row[0] = action[(first + t) * jn + j];
        row[1] = joint[0];
        row[2] = joint[1];
      }
    return;
  }
  const float* const* a = io->arrays;
  const float *mean = a[kFeatureMean], *std_dev = a[kFeatureStd], *mask = a[kRelativeMask];
  for (int64_t i = 0; i < n; ++i)
    for (int64_t t = 0; t < t_len; ++t) {
      const float* root = features + (first + t) * sd;
      const float* node = root + i * kNodeFeatures;
      float* row = s.x + (i * t_len + t) * kNodeFeatures;
      for (int64_t f = 0; f < kNodeFeatures; ++f) {
        const int64_t column = i * kNodeFeatures + f;  // the same operations, in the same order, as the torch path
        const float relative = node[f] - root[f] * mask[f];
        row[f] = clamp_input((relative - mean[column]) / std_dev[column], io->clip);
      }
    }
  for (int64_t j = 0; j < jn; ++j)
    for (int64_t t = 0; t < t_len; ++t) {
      float* row = s.p + (j * t_len + t) * 3;
      const int64_t column = n * kNodeFeatures + j * kJointFeatures;
      const float* joint = features + (first + t) * sd + column;
      row[0] = clamp_input((action[(first + t) * jn + j] - a[kActionMean][j]) / a[kActionStd][j], io->clip);
      row[1] = clamp_input((joint[0] - mean[column]) / std_dev[column], io->clip);
      row[2] = clamp_input((joint[1] - mean[column + 1]) / std_dev[column + 1], io->clip);
    }
}

// One output value: the network's delta (io null) or the model's next state.
inline float output_value(const Io* io, const float* state_row, int64_t column, float raw) {
  if (io == nullptr) return raw;
  const float delta = io->arrays[kDeltaMean][column] + raw * io->arrays[kDeltaScale][column];
  return delta + state_row[column];
}

void run_tile(const Program& pg, const Io* io, Scratch& s, const float* features, const float* action, float* out,
              int64_t first, int64_t t_count) {
  const int64_t n = pg.nodes, jn = pg.joints, en = pg.edges, h = pg.hidden, t_len = t_count;
  const int64_t sd = pg.state_dim, h3 = 3 * h, h2 = 2 * h;
  const float* const* w = pg.w;
  load_inputs(pg, io, s, features, action, first, t_len);

  // --- block 1 ---
  gemm(n * t_len, kNodeFeatures, h3, s.x, kNodeFeatures, w[kX1], s.nt1, h3, false);  // [sender|receiver|node]
  gemm(jn * t_len, 3, h, s.p, 3, w[kQ1], s.q, h, false);
  for (int64_t e = 0; e < en; ++e) {
    const int64_t snd = pg.senders[e], rcv = pg.receivers[e], jt = pg.edge_joints[e];
    for (int64_t t = 0; t < t_len; ++t) {
      const float* terms[] = {s.nt1 + (snd * t_len + t) * h3, s.nt1 + (rcv * t_len + t) * h3 + h,
                              s.q + (jt * t_len + t) * h, w[kCe1] + e * h};
      add_relu_rows(s.he1 + (e * t_len + t) * h, terms, 4, h);
    }
  }
  std::fill(s.agg, s.agg + n * t_len * h, 0.0f);
  for (int64_t e = 0; e < en; ++e) {
    float* target = s.agg + pg.receivers[e] * t_len * h;
    const float* source = s.he1 + e * t_len * h;
    for (int64_t k = 0; k < t_len * h; k += 8) store8(target + k, load8(target + k) + load8(source + k));
  }
  for (int64_t i = 0; i < n; ++i)
    for (int64_t t = 0; t < t_len; ++t) {
      float* row = s.hn + (i * t_len + t) * h;
      const float* node_term = s.nt1 + (i * t_len + t) * h3 + h2;
      const float* constant = w[kCn1] + i * h;
      for (int64_t k = 0; k < h; k += 8) store8(row + k, load8(node_term + k) + load8(constant + k));
    }
  gemm(n * t_len, h, h, s.agg, h, w[kA1], s.hn, h, true);
  for (int64_t k = 0; k < n * t_len * h; k += 8) store8(s.hn + k, relu8(load8(s.hn + k)));

  // f_g on (sum of node hiddens | sum of edge hiddens), one row per graph; every edge has one receiver, so the
  // edge sum is the sum of the nodes' aggregates (N rows instead of E).
  std::fill(s.sums, s.sums + t_len * h2, 0.0f);
  for (int64_t i = 0; i < n; ++i)
    for (int64_t t = 0; t < t_len; ++t) {
      float* row = s.sums + t * h2;
      const float* node = s.hn + (i * t_len + t) * h;
      const float* aggregate = s.agg + (i * t_len + t) * h;
      for (int64_t k = 0; k < h; k += 8) {
        store8(row + k, load8(row + k) + load8(node + k));
        store8(row + h + k, load8(row + h + k) + load8(aggregate + k));
      }
    }
  const int64_t hg = pg.global_hidden;
  for (int64_t t = 0; t < t_len; ++t) std::memcpy(s.gpre + t * hg, w[kBg1], hg * sizeof(float));
  gemm(t_len, h2, hg, s.sums, h2, w[kG1], s.gpre, hg, true);
  for (int64_t k = 0; k < t_len * hg; k += 8) store8(s.gpre + k, relu8(load8(s.gpre + k)));
  // f_g's last layer composed with block 2's global columns: the global latent itself is never needed.
  for (int64_t t = 0; t < t_len; ++t) std::memcpy(s.gg + t * h2, w[kBgg], h2 * sizeof(float));
  gemm(t_len, hg, h2, s.gpre, hg, w[kGG], s.gg, h2, true);  // block 2's global terms [f_e | f_n]

  // --- block 2 on concat(block 1's output, G): the latent pieces through composed weights ---
  gemm(n * t_len, h, h3, s.hn, h, w[kL2], s.nt2, h3, false);
  gemm(n * t_len, kNodeFeatures, h3, s.x, kNodeFeatures, w[kX2], s.nt2, h3, true);
  gemm(en * t_len, h, h, s.he1, h, w[kEl], s.he2, h, false);
  gemm(jn * t_len, 3, h, s.p, 3, w[kQ2], s.q, h, false);
  for (int64_t e = 0; e < en; ++e) {
    const int64_t snd = pg.senders[e], rcv = pg.receivers[e], jt = pg.edge_joints[e];
    for (int64_t t = 0; t < t_len; ++t) {
      float* row = s.he2 + (e * t_len + t) * h;
      const float* terms[] = {row, s.nt2 + (snd * t_len + t) * h3, s.nt2 + (rcv * t_len + t) * h3 + h,
                              s.q + (jt * t_len + t) * h, s.gg + t * h2, w[kCe2] + e * h};
      add_relu_rows(row, terms, 6, h);
    }
  }
  std::fill(s.agg, s.agg + n * t_len * h, 0.0f);
  for (int64_t e = 0; e < en; ++e) {
    float* target = s.agg + pg.receivers[e] * t_len * h;
    const float* source = s.he2 + e * t_len * h;
    for (int64_t k = 0; k < t_len * h; k += 8) store8(target + k, load8(target + k) + load8(source + k));
  }
  for (int64_t i = 0; i < n; ++i)  // block 1's node hiddens are consumed: reuse the buffer
    for (int64_t t = 0; t < t_len; ++t) {
      float* row = s.hn + (i * t_len + t) * h;
      const float* node_term = s.nt2 + (i * t_len + t) * h3 + h2;
      const float* global_term = s.gg + t * h2 + h;
      const float* constant = w[kCn2] + i * h;
      for (int64_t k = 0; k < h; k += 8)
        store8(row + k, load8(node_term + k) + load8(global_term + k) + load8(constant + k));
    }
  gemm(n * t_len, h, h, s.agg, h, w[kA2], s.hn, h, true);
  for (int64_t k = 0; k < n * t_len * h; k += 8) store8(s.hn + k, relu8(load8(s.hn + k)));

  // --- heads, written straight into the state-delta layout [node deltas (N x 13) | joint deltas] ---
  if (pg.per_node_head)
    for (int64_t i = 0; i < n; ++i)
      gemm(t_len, h, kNodeOut, s.hn + i * t_len * h, h, w[kHead] + i * h * kNodeOut, s.node_out + i * t_len * kNodeOut,
           kNodeOut, false);
  else
    gemm(n * t_len, h, kNodeOut, s.hn, h, w[kHead], s.node_out, kNodeOut, false);
  for (int64_t i = 0; i < n; ++i)
    for (int64_t t = 0; t < t_len; ++t) {
      const float* state_row = features + (first + t) * sd;
      float* target = out + (first + t) * sd + i * kNodeFeatures;
      const float* source = s.node_out + (i * t_len + t) * kNodeOut;
      const float* bias = w[kHeadBias] + i * kNodeOut;
      for (int64_t f = 0; f < kNodeFeatures; ++f)
        target[f] = output_value(io, state_row, i * kNodeFeatures + f, source[f] + bias[f]);
      if (io != nullptr && io->renormalise) {  // as gn_model.model.renormalise_quaternions
        float* quaternion = target + kQuaternion;
        float squares = 0.0f;
        for (int64_t c = 0; c < 4; ++c) squares += quaternion[c] * quaternion[c];
        const float norm = std::max(std::sqrt(squares), 1e-8f);
        for (int64_t c = 0; c < 4; ++c) quaternion[c] /= norm;
      }
    }
  for (int64_t j = 0; j < jn; ++j)  // joint j = edges j and J + j (both directions)
    for (int64_t k = 0; k < t_len * h; k += 8)
      store8(s.q + j * t_len * h + k, load8(s.he2 + j * t_len * h + k) + load8(s.he2 + (jn + j) * t_len * h + k));
  gemm(jn * t_len, h, kJointOut, s.q, h, w[kJoint], s.joint_out, kJointOut, false);
  for (int64_t j = 0; j < jn; ++j)
    for (int64_t t = 0; t < t_len; ++t) {
      const float* state_row = features + (first + t) * sd;
      const int64_t column = n * kNodeFeatures + j * kJointFeatures;
      const float* source = s.joint_out + (j * t_len + t) * kJointOut;
      for (int64_t f = 0; f < kJointFeatures; ++f)
        out[(first + t) * sd + column + f] = output_value(io, state_row, column + f, source[f] + w[kJointBias][f]);
    }
}

// Each worker takes the next untaken tile until none is left: when another process holds one of the cores,
// the other worker does the remaining tiles instead of waiting for a fixed half.
void run_tiles(const Program& pg, const Io* io, const float* features, const float* action, float* out, int64_t batch,
               std::atomic<int64_t>* next_tile) {
  Scratch scratch(pg);
  const int64_t tiles = (batch + pg.tile - 1) / pg.tile;
  for (int64_t tile = next_tile->fetch_add(1); tile < tiles; tile = next_tile->fetch_add(1)) {
    const int64_t first = tile * pg.tile;
    run_tile(pg, io, scratch, features, action, out, first, std::min(pg.tile, batch - first));
  }
}

}  // namespace

namespace {

int run(const int64_t* dims, const int64_t* topology, const float* const* weights, const Io* io, const float* features,
        const float* action, float* out, int64_t batch, int64_t threads) {
  Program pg{dims[kNodes], dims[kJoints], dims[kEdges], dims[kHidden], dims[kGlobalHidden], dims[kPerNodeHead],
             dims[kStateDim], dims[kTile], topology, topology + dims[kEdges], topology + 2 * dims[kEdges], weights};
  if (pg.hidden % 8 || pg.global_hidden % 8 || pg.tile < 1 || pg.edges != 2 * pg.joints ||
      pg.state_dim != pg.nodes * kNodeFeatures + pg.joints * kJointFeatures || batch < 0)
    return 1;
  if (batch == 0) return 0;
  const int64_t tiles = (batch + pg.tile - 1) / pg.tile;
  const int64_t workers = std::max<int64_t>(1, std::min(threads, tiles));
  std::atomic<int64_t> next_tile{0};
#ifdef _OPENMP
  // Built with -fopenmp, this library binds to the OpenMP runtime torch already loaded (the same
  // libgomp.so.1): the kernel runs on torch's own worker threads. With a second thread pool, torch's
  // idle OpenMP workers, which spin for a while after every torch op, would hold the other core.
#pragma omp parallel num_threads(static_cast<int>(workers))
  run_tiles(pg, io, features, action, out, batch, &next_tile);
#else
  std::vector<std::thread> pool;
  pool.reserve(workers - 1);
  for (int64_t k = 1; k < workers; ++k)
    pool.emplace_back(run_tiles, std::cref(pg), io, features, action, out, batch, &next_tile);
  run_tiles(pg, io, features, action, out, batch, &next_tile);
  for (auto& thread : pool) thread.join();
#endif
  return 0;
}

}  // namespace

extern "C" {

// The network alone. Returns 0 on success, 1 on invalid dimensions. All arrays contiguous float32 / int64.
// dims: see enum Dim; topology: senders[E], receivers[E], edge_joints[E];
// features [batch, state_dim] (normalised), action [batch, joints] (normalised), out [batch, state_dim] (raw delta).
int gn_fused_forward(const int64_t* dims, const int64_t* topology, const float* const* weights,
                     const float* features, const float* action, float* out, int64_t batch, int64_t threads) {
  return run(dims, topology, weights, nullptr, features, action, out, batch, threads);
}

// The whole model step: state [batch, state_dim] (SI), action [batch, joints] -> out = next state (SI; must not
// alias state). io_arrays: enum IoArray (feature mean / std [state_dim], action mean / std [joints], delta mean /
// scale [state_dim], relative mask [13]); io_params: enum IoParam (clip, renormalise 0 / 1).
int gn_fused_step(const int64_t* dims, const int64_t* topology, const float* const* weights,
                  const float* const* io_arrays, const float* io_params, const float* state, const float* action,
                  float* out, int64_t batch, int64_t threads) {
  const Io io{io_arrays, io_params[kClip], io_params[kRenormalise] != 0.0f};
  return run(dims, topology, weights, &io, state, action, out, batch, threads);
}

int gn_fused_abi_version() { return 2; }

// 1 when the threads are OpenMP's (torch's runtime), 0 for the std::thread fallback.
int gn_fused_uses_openmp() {
#ifdef _OPENMP
  return 1;
#else
  return 0;
#endif
}
}
