// How long one cache line takes to go from one vCPU to the other and back:
// two threads, pinned to cpus 0 and 1, hand a counter to each other through
// one shared line, 2 million times. The two-thread step moves hundreds of
// such lines a step at N = 1000 (the particles and pair outputs at the
// shares' boundary: 13% of the contacts cross it), so this time weighs on
// what a second thread can give there (docs/performance.md, 2026-12-22
// second session):
//   gcc -O2 -pthread -o /tmp/pingpong benches/two_vcpus/pingpong.c
//   /tmp/pingpong        # prints "<ns> ns/roundtrip"
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdio.h>
#include <sys/mman.h>
#include <time.h>

#define ROUNDS 2000000L

static _Atomic long *line;

static void pin(int cpu) {
  cpu_set_t set;
  CPU_ZERO(&set);
  CPU_SET(cpu, &set);
  pthread_setaffinity_np(pthread_self(), sizeof set, &set);
}

// The far side: waits for each odd value, answers with the next even one.
static void *answer(void *unused) {
  (void)unused;
  pin(1);
  for (long i = 0; i < ROUNDS; i++) {
    while (atomic_load_explicit(line, memory_order_acquire) != 2 * i + 1)
      ;
    atomic_store_explicit(line, 2 * i + 2, memory_order_release);
  }
  return NULL;
}

int main(void) {
  // a fresh page of its own, so that nothing else shares the line
  char *page = mmap(NULL, 4096, PROT_READ | PROT_WRITE,
                    MAP_PRIVATE | MAP_ANONYMOUS | MAP_POPULATE, -1, 0);
  if (page == MAP_FAILED) {
    perror("mmap");
    return 1;
  }
  line = (_Atomic long *)page;
  atomic_store(line, 0);
  pin(0);
  pthread_t far;
  pthread_create(&far, NULL, answer, NULL);
  struct timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (long i = 0; i < ROUNDS; i++) {
    atomic_store_explicit(line, 2 * i + 1, memory_order_release);
    while (atomic_load_explicit(line, memory_order_acquire) != 2 * i + 2)
      ;
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  pthread_join(far, NULL);
  double ns = ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / ROUNDS;
  printf("%.1f ns/roundtrip\n", ns);
  return 0;
}
