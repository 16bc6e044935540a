
/* wamqp: DAQP's per-solve allocations from a static arena (wamqp/control/native.py).
 *
 * CasADi's generated DAQP call sets DAQP up and frees it on every solve: about twenty
 * malloc/free pairs per tick, each glibc's general path. The library is linked with
 * -Wl,--wrap=malloc,--wrap=free, so every malloc/free of the generated code and of the
 * DAQP archive linked into it lands here: blocks come from the arena (16-byte aligned,
 * as malloc's), and when the last one is freed the arena starts over. A request that
 * does not fit goes to the real malloc, whose blocks go back to the real free. The
 * tick runs with the GIL held (one thread in this library at a time), so the counters
 * need no lock.
 */
#include <stddef.h>
#include <stdint.h>

void *__real_malloc(size_t size);
void __real_free(void *ptr);

#define WAMQP_ARENA_BYTES (1u << 20)
static _Alignas(64) unsigned char wamqp_arena[WAMQP_ARENA_BYTES];
static size_t wamqp_arena_top = 0;
static long long wamqp_arena_live = 0;
static long long wamqp_arena_spilled = 0;

void *__wrap_malloc(size_t size) {
  size_t rounded = (size + 15u) & ~(size_t)15u;
  if (size > 0 && rounded >= size && rounded <= WAMQP_ARENA_BYTES - wamqp_arena_top) {
    void *p = wamqp_arena + wamqp_arena_top;
    wamqp_arena_top += rounded;
    ++wamqp_arena_live;
    return p;
  }
  ++wamqp_arena_spilled;
  return __real_malloc(size);
}

void __wrap_free(void *ptr) {
  uintptr_t p = (uintptr_t)ptr, lo = (uintptr_t)wamqp_arena;
  if (p >= lo && p < lo + WAMQP_ARENA_BYTES) {
    if (--wamqp_arena_live == 0) wamqp_arena_top = 0;
    return;
  }
  __real_free(ptr);
}

/* For tests: blocks outstanding, bytes in use, requests sent to the real malloc. */
void wamqp_arena_stats(long long *live, long long *top, long long *spilled) {
  *live = wamqp_arena_live;
  *top = (long long)wamqp_arena_top;
  *spilled = wamqp_arena_spilled;
}
