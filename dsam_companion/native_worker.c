#include <errno.h>
#include <pthread.h>
#include <sched.h>
#include <stdlib.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

#if defined(__linux__)
#define NAME_WAIT_CLOCK_ CLOCK_MONOTONIC
#else
#define NAME_WAIT_CLOCK_ CLOCK_REALTIME /* no pthread_condattr_setclock */
#endif

typedef struct {
  pthread_t thread;
  pthread_mutex_t mutex;
  pthread_cond_t cond;
  int pending, quit, started, done;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  int rc; double t0, t1, cpu;
  long tid;
} NAME_worker_t;

static double NAME_clock_(clockid_t id) {
  struct timespec ts;
  clock_gettime(id, &ts);
  return (double) ts.tv_sec + 1e-9 * (double) ts.tv_nsec;
}

static void* NAME_worker_loop_(void* p) {
  NAME_worker_t* k = (NAME_worker_t*) p;
  double t0, c0, t1, c1;
  int rc;
  pthread_mutex_lock(&k->mutex);
#if defined(__linux__)
  k->tid = (long) syscall(SYS_gettid);
#else
  k->tid = 0; /* no OS thread id to schedule by */
#endif
  k->started = 1;
  pthread_cond_broadcast(&k->cond);
  for (;;) {
    while (!k->pending && !k->quit) pthread_cond_wait(&k->cond, &k->mutex);
    if (k->quit) break;
    k->pending = 0;
    pthread_mutex_unlock(&k->mutex);
    t0 = NAME_clock_(CLOCK_MONOTONIC);
    c0 = NAME_clock_(CLOCK_THREAD_CPUTIME_ID);
    rc = NAME(k->arg, k->res, k->iw, k->w, 0);
    c1 = NAME_clock_(CLOCK_THREAD_CPUTIME_ID);
    t1 = NAME_clock_(CLOCK_MONOTONIC);
    pthread_mutex_lock(&k->mutex);
    k->rc = rc; k->t0 = t0; k->t1 = t1; k->cpu = c1 - c0;
    __atomic_store_n(&k->done, 1, __ATOMIC_RELEASE);
    pthread_cond_broadcast(&k->cond);
  }
  pthread_mutex_unlock(&k->mutex);
  return NULL;
}

/* a worker for these buffers, time-shared (SCHED_OTHER, whatever its creator runs under); NULL on failure */
CASADI_SYMBOL_EXPORT void* NAME_worker_new(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w) {
  NAME_worker_t* k = (NAME_worker_t*) calloc(1, sizeof(NAME_worker_t));
  pthread_attr_t attr;
  pthread_condattr_t cattr;
  struct sched_param sp;
  int err;
  if (!k) return NULL;
  k->arg = arg; k->res = res; k->iw = iw; k->w = w; k->done = 1; k->rc = -1;
  pthread_mutex_init(&k->mutex, NULL);
  pthread_condattr_init(&cattr);
#if defined(__linux__)
  pthread_condattr_setclock(&cattr, CLOCK_MONOTONIC);
#endif
  pthread_cond_init(&k->cond, &cattr);
  pthread_condattr_destroy(&cattr);
  pthread_attr_init(&attr);
  sp.sched_priority = 0;
  pthread_attr_setinheritsched(&attr, PTHREAD_EXPLICIT_SCHED);
  pthread_attr_setschedpolicy(&attr, SCHED_OTHER);
  pthread_attr_setschedparam(&attr, &sp);
  err = pthread_create(&k->thread, &attr, NAME_worker_loop_, k);
  pthread_attr_destroy(&attr);
  if (err) {
    pthread_cond_destroy(&k->cond);
    pthread_mutex_destroy(&k->mutex);
    free(k);
    return NULL;
  }
  pthread_mutex_lock(&k->mutex);
  while (!k->started) pthread_cond_wait(&k->cond, &k->mutex);
  pthread_mutex_unlock(&k->mutex);
  return k;
}

CASADI_SYMBOL_EXPORT long NAME_worker_tid(void* p) { return ((NAME_worker_t*) p)->tid; }

/* 0: started; -1: the previous call is still running */
CASADI_SYMBOL_EXPORT int NAME_worker_submit(void* p) {
  NAME_worker_t* k = (NAME_worker_t*) p;
  pthread_mutex_lock(&k->mutex);
  if (!k->done || k->pending) {
    pthread_mutex_unlock(&k->mutex);
    return -1;
  }
  __atomic_store_n(&k->done, 0, __ATOMIC_RELEASE);
  k->pending = 1;
  pthread_cond_broadcast(&k->cond);
  pthread_mutex_unlock(&k->mutex);
  return 0;
}

CASADI_SYMBOL_EXPORT int NAME_worker_done(void* p) {
  return __atomic_load_n(&((NAME_worker_t*) p)->done, __ATOMIC_ACQUIRE);
}

/* wait until done, at most timeout_s (< 0: no limit); 1 if done */
CASADI_SYMBOL_EXPORT int NAME_worker_wait(void* p, double timeout_s) {
  NAME_worker_t* k = (NAME_worker_t*) p;
  struct timespec ts;
  int done;
  pthread_mutex_lock(&k->mutex);
  if (timeout_s < 0) {
    while (!k->done) pthread_cond_wait(&k->cond, &k->mutex);
  } else {
    double until = NAME_clock_(NAME_WAIT_CLOCK_) + timeout_s;
    ts.tv_sec = (time_t) until;
    ts.tv_nsec = (long) ((until - (double) ts.tv_sec) * 1e9);
    if (ts.tv_nsec >= 1000000000L) { ts.tv_sec += 1; ts.tv_nsec -= 1000000000L; }
    while (!k->done) {
      if (pthread_cond_timedwait(&k->cond, &k->mutex, &ts) == ETIMEDOUT) break;
    }
  }
  done = k->done;
  pthread_mutex_unlock(&k->mutex);
  return done;
}

/* out: return code, call start, call end (CLOCK_MONOTONIC, s), the thread's CPU time in the call (s) */
CASADI_SYMBOL_EXPORT void NAME_worker_result(void* p, double* out) {
  NAME_worker_t* k = (NAME_worker_t*) p;
  pthread_mutex_lock(&k->mutex);
  out[0] = (double) k->rc; out[1] = k->t0; out[2] = k->t1; out[3] = k->cpu;
  pthread_mutex_unlock(&k->mutex);
}

/* waits for a call in flight, then ends the thread and frees the worker */
CASADI_SYMBOL_EXPORT void NAME_worker_free(void* p) {
  NAME_worker_t* k = (NAME_worker_t*) p;
  pthread_mutex_lock(&k->mutex);
  k->quit = 1;
  pthread_cond_broadcast(&k->cond);
  pthread_mutex_unlock(&k->mutex);
  pthread_join(k->thread, NULL);
  pthread_cond_destroy(&k->cond);
  pthread_mutex_destroy(&k->mutex);
  free(k);
}
