// One mj_step of every lane, as an XLA FFI handler on the CPU (hopper_mjx/sim/c_ffi.py builds and registers it).
//
// Why: a jax.pure_callback per physics substep costs ~0.25 ms of JAX's Python machinery before MuJoCo steps
// at all (docs/performance.md, "Where a substep goes"); here XLA calls straight into C++.
//
// The fields are c_physics.py's, one float32 buffer each with the lanes leading: time, qpos, qvel, act,
// qacc_warmstart, ctrl, xfrc_applied, mocap_pos, mocap_quat in; time, qpos, qvel, act, qacc_warmstart and
// sensordata out. A lane MuJoCo rejects (an error, or its instability check resetting the lane) comes back
// with NaN in all but the time.

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "mujoco/mujoco.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int64_t kLanesPerTake = 4;

// A fixed set of threads that run one job at a time with the caller (worker 0). Between calls a worker spins for
// up to kSpin before it sleeps: the env calls again after ~0.03-0.2 ms of XLA work per physics substep, and waking
// a sleeping thread cost more than stepping 16 lanes here (probe: 2 threads stepped 16 lanes slower than 1).
constexpr auto kSpin = std::chrono::microseconds(300);

inline void Pause() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#else
  std::this_thread::yield();
#endif
}

// Spin until ready() holds or kSpin has passed; true if it holds.
template <typename Ready>
bool SpinFor(Ready ready) {
  const auto until = std::chrono::steady_clock::now() + kSpin;
  for (int i = 0;; ++i) {
    if (ready()) return true;
    if ((i & 63) == 0 && std::chrono::steady_clock::now() > until) return false;
    Pause();
  }
}

class Pool {
 public:
  explicit Pool(int size) : size_(size) {
    for (int w = 1; w < size; ++w) std::thread([this, w] { Serve(w); }).detach();  // they live as long as the process
  }

  int size() const { return size_; }

  // Run job(w) on every worker w in [0, size) and return when all are done.
  void Run(const std::function<void(int)>& job) {
    {
      std::lock_guard<std::mutex> guard(mutex_);
      job_ = &job;
      pending_.store(size_ - 1, std::memory_order_relaxed);
      generation_.fetch_add(1, std::memory_order_release);  // a spinning worker sees job_ once it sees this
    }
    start_.notify_all();
    job(0);
    auto finished = [this] { return pending_.load(std::memory_order_acquire) == 0; };
    if (SpinFor(finished)) return;
    std::unique_lock<std::mutex> lock(mutex_);
    done_.wait(lock, finished);
  }

 private:
  void Serve(int w) {
    uint64_t seen = 0;
    for (;;) {
      auto called = [&] { return generation_.load(std::memory_order_acquire) != seen; };
      if (!SpinFor(called)) {
        std::unique_lock<std::mutex> lock(mutex_);
        start_.wait(lock, called);
      }
      seen = generation_.load(std::memory_order_acquire);
      (*job_)(w);
      if (pending_.fetch_sub(1, std::memory_order_acq_rel) == 1) {
        std::lock_guard<std::mutex> guard(mutex_);  // the caller checks `finished` under the mutex before it sleeps
        done_.notify_one();
      }
    }
  }

  const int size_;
  std::mutex mutex_;
  std::condition_variable start_, done_;
  const std::function<void(int)>* job_ = nullptr;
  std::atomic<int> pending_{0};
  std::atomic<uint64_t> generation_{0};
};

// One registered model, an mjData per thread and the threads, kept between calls. Every lane's whole state comes
// in and goes out with each call, so a thread steps its lanes one after another in the same mjData, which stays
// in its cache (as mujoco.batch does; one mjData per lane ran ~30% slower at 1024 lanes here).
struct Stepper {
  const mjModel* model = nullptr;
  std::vector<mjData*> workers;
  std::unique_ptr<Pool> pool;
  std::mutex lock;  // one call at a time per model: the workers' mjData are shared
};

// Never freed, not even at exit: a compiled program may call a stepper until the process ends, and its pool's
// threads wait on it.
std::mutex registry_lock;
auto* registry = new std::map<int64_t, std::unique_ptr<Stepper>>;
int64_t next_key = 0;

constexpr int kIn = 9, kOut = 6;  // c_physics.py's STATE_FIELDS + INPUT_FIELDS, and OUTPUT_FIELDS, in order

// Each field's width per lane, and where it lives in an mjData.
std::array<int, kIn> InputWidths(const mjModel* m) {
  return {1, m->nq, m->nv, m->na, m->nv, m->nu, 6 * m->nbody, 3 * m->nmocap, 4 * m->nmocap};
}
std::array<int, kOut> OutputWidths(const mjModel* m) { return {1, m->nq, m->nv, m->na, m->nv, m->nsensordata}; }
std::array<mjtNum*, kIn> InputFields(mjData* d) {
  return {&d->time, d->qpos, d->qvel, d->act, d->qacc_warmstart, d->ctrl, d->xfrc_applied, d->mocap_pos, d->mocap_quat};
}
std::array<mjtNum*, kOut> OutputFields(mjData* d) {
  return {&d->time, d->qpos, d->qvel, d->act, d->qacc_warmstart, d->sensordata};
}

// How often MuJoCo's instability check reset this lane in this step (it counts after resetting the data).
int Resets(const mjData* d) {
  return d->warning[mjWARN_BADQPOS].number + d->warning[mjWARN_BADQVEL].number + d->warning[mjWARN_BADQACC].number;
}

struct Lanes {
  std::array<const float*, kIn> in;
  std::array<float*, kOut> out;
  std::array<int, kIn> in_width;
  std::array<int, kOut> out_width;
};

void StepLane(const mjModel* m, mjData* d, const Lanes& lanes, int64_t i) {
  const std::array<mjtNum*, kIn> to = InputFields(d);
  for (int f = 0; f < kIn; ++f) {
    const float* from = lanes.in[f] + i * lanes.in_width[f];
    for (int k = 0; k < lanes.in_width[f]; ++k) to[f][k] = from[k];
  }
  for (mjWarningStat& w : d->warning) w.number = 0;
  bool failed = false;
  try {
    mj_step(m, d);  // the Python bindings' error handler throws; a lane's error must not end the process
  } catch (...) {
    failed = true;
    mj_resetData(m, d);  // the error may have left the stack marked
  }
  failed = failed || Resets(d) > 0;  // the instability check reset the lane to qpos0
  const std::array<mjtNum*, kOut> from = OutputFields(d);
  for (int f = 0; f < kOut; ++f) {
    float* to_lane = lanes.out[f] + i * lanes.out_width[f];
    const bool blank = failed && f > 0;  // a rejected lane keeps its time, all else NaN
    for (int k = 0; k < lanes.out_width[f]; ++k) {
      to_lane[k] = blank ? std::numeric_limits<float>::quiet_NaN() : static_cast<float>(from[f][k]);
    }
  }
}

using In = ffi::Buffer<ffi::F32>;
using Out = ffi::ResultBuffer<ffi::F32>;

// Fields come and go as separate buffers (no packing in XLA: it cost ~6% of a step at 4096 lanes here).
ffi::Error Step(In time, In qpos, In qvel, In act, In warmstart, In ctrl, In xfrc, In mocap_pos, In mocap_quat,
                Out time_out, Out qpos_out, Out qvel_out, Out act_out, Out warmstart_out, Out sensordata_out,
                int64_t key) {
  Stepper* s;
  {
    std::lock_guard<std::mutex> guard(registry_lock);
    auto found = registry->find(key);
    if (found == registry->end()) return ffi::Error::InvalidArgument("hopper_c_step: unknown model key");
    s = found->second.get();
  }
  const mjModel* m = s->model;
  const int64_t n = time.element_count();
  const std::array<const In*, kIn> ins = {&time, &qpos, &qvel, &act, &warmstart, &ctrl, &xfrc, &mocap_pos, &mocap_quat};
  const std::array<Out*, kOut> outs = {&time_out, &qpos_out, &qvel_out, &act_out, &warmstart_out, &sensordata_out};
  Lanes lanes{{}, {}, InputWidths(m), OutputWidths(m)};
  for (int f = 0; f < kIn; ++f) {
    if (ins[f]->element_count() != static_cast<size_t>(n * lanes.in_width[f])) {
      return ffi::Error::InvalidArgument("hopper_c_step: an input's size does not match the model");
    }
    lanes.in[f] = ins[f]->typed_data();
  }
  for (int f = 0; f < kOut; ++f) {
    if ((*outs[f])->element_count() != static_cast<size_t>(n * lanes.out_width[f])) {
      return ffi::Error::InvalidArgument("hopper_c_step: an output's size does not match the model");
    }
    lanes.out[f] = (*outs[f])->typed_data();
  }
  std::lock_guard<std::mutex> guard(s->lock);
  // Lanes are handed out a few at a time, so a thread the OS delays does not hold up the others.
  std::atomic<int64_t> next{0};
  s->pool->Run([&](int w) {
    for (int64_t begin; (begin = next.fetch_add(kLanesPerTake)) < n;) {
      for (int64_t i = begin; i < std::min(n, begin + kLanesPerTake); ++i) StepLane(m, s->workers[w], lanes, i);
    }
  });
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(HopperCStep, Step,
                              ffi::Ffi::Bind()
                                  .Arg<In>()  // time
                                  .Arg<In>()  // qpos
                                  .Arg<In>()  // qvel
                                  .Arg<In>()  // act
                                  .Arg<In>()  // qacc_warmstart
                                  .Arg<In>()  // ctrl
                                  .Arg<In>()  // xfrc_applied
                                  .Arg<In>()  // mocap_pos
                                  .Arg<In>()  // mocap_quat
                                  .Ret<In>()  // time
                                  .Ret<In>()  // qpos
                                  .Ret<In>()  // qvel
                                  .Ret<In>()  // act
                                  .Ret<In>()  // qacc_warmstart
                                  .Ret<In>()  // sensordata
                                  .Attr<int64_t>("key"));

extern "C" {

// Register a model (the address of a live mjModel) stepped on `threads` threads; returns the key the handler
// takes. The caller keeps the model alive for the life of the process (a compiled program may name the key).
int64_t hopper_register(int64_t model_address, int threads) {
  auto s = std::make_unique<Stepper>();
  s->model = reinterpret_cast<const mjModel*>(model_address);
  for (int w = 0; w < std::max(1, threads); ++w) s->workers.push_back(mj_makeData(s->model));
  s->pool = std::make_unique<Pool>(static_cast<int>(s->workers.size()));
  std::lock_guard<std::mutex> guard(registry_lock);
  (*registry)[next_key] = std::move(s);
  return next_key++;
}

// Each field's width per lane, in c_physics.py's order (it checks them against its own at registration).
void hopper_widths(int64_t model_address, int* in, int* out) {
  const mjModel* m = reinterpret_cast<const mjModel*>(model_address);
  const std::array<int, kIn> w_in = InputWidths(m);
  const std::array<int, kOut> w_out = OutputWidths(m);
  std::copy(w_in.begin(), w_in.end(), in);
  std::copy(w_out.begin(), w_out.end(), out);
}
}
