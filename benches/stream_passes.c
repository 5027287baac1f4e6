// The memory floor of a Verlet step: the drift and kick passes of the engine (the same
// arrays, reads and writes, in blocks of BLOCK as the engine's sweep) without the pair
// forces, at N = 10^4, 10^5, 10^6. What it shows: the ns per particle-step of passes that
// do ~15 flops per particle grow ~2.6x from N = 10^4 (arrays in L3) to 10^6 (from memory),
// so a step that must leave every particle's state in memory (it is published and
// analysed every step) cannot scale within 1.3x from 10^4 to 10^6 on this host whatever
// the pair kernel does.
//
// With -DRING the half-step velocities go to a ring of 4 * BLOCK slots, as the engine's
// sweep keeps them (two arrays fewer from memory).
//
//   gcc -O3 -march=native benches/stream_passes.c -o /tmp/stream_passes && /tmp/stream_passes
//   gcc -O3 -march=native -DRING benches/stream_passes.c -o /tmp/stream_ring && /tmp/stream_ring
//   gcc -O3 -march=native -DRING -DBLOCK=256 ...   (shorter blocks: 1024 measured faster)
#include <stdio.h>
#include <stdlib.h>
#include "stream_drift.h"
// Particles per block (the engine's `BLOCK`, 1024; 256 was measured slower).
#ifndef BLOCK
#define BLOCK 1024
#endif
// One block: drift (reads x y vx vy ax ay, writes them and vhx vhy), a stand-in for the
// pair forces on the block (one add per particle), the kick (reads x y ax ay vhx vhy xb yb,
// writes vx vy ay) with the rebuild test. hx, hy point at the block's first half-step slot.
static int block(long b, long e, double *R x, double *R y, double *R vx, double *R vy,
                 double *R ax, double *R ay, double *R hx, double *R hy, double *R xb,
                 double *R yb) {
  int far = 0;
  drift(b, e, x, y, vx, vy, ax, ay, hx, hy);
  for (long i = b; i < e; i++) {
    double axi = ax[i], ayi = ay[i] - 10;
    ay[i] = ayi;
    vx[i] = hx[i - b] + hh * axi; vy[i] = hy[i - b] + hh * ayi;
    double dx = x[i] - xb[i], dy = y[i] - yb[i];
    far |= dx * dx + dy * dy > 1e9;
  }
  return far;
}
int main(void) {
  long sizes[] = {10000, 100000, 1000000};
  for (int s = 0; s < 3; s++) {
    long n = sizes[s];
    int reps = (int)(3e8 / n / 10);
    double *a[10];
    for (int k = 0; k < 10; k++) {
      a[k] = aligned_alloc(64, n * 8);
      for (long i = 0; i < n; i++) a[k][i] = i * 1e-9 + k;
    }
    double best[3];
    int far = 0;
    for (int rep = 0; rep < 3; rep++) {
      double t0 = now();
      for (int r = 0; r < reps; r++)
        for (long b = 0; b < n; b += BLOCK) {
#ifdef RING
          long slot = b & (4 * BLOCK - 1);
#else
          long slot = b;
#endif
          far |= block(b, b + BLOCK < n ? b + BLOCK : n, a[0], a[1], a[2], a[3], a[4], a[5],
                       a[6] + slot, a[7] + slot, a[8], a[9]);
        }
      best[rep] = (now() - t0) * 1e9 / reps / n;
    }
    // median of 3
    double m = best[0] + best[1] + best[2];
    double lo = best[0], hi = best[0];
    for (int k = 1; k < 3; k++) { if (best[k] < lo) lo = best[k]; if (best[k] > hi) hi = best[k]; }
    printf("N = %7ld: %.2f ns per particle-step (median of 3)%s\n", n, m - lo - hi,
           far ? " far" : "");
    for (int k = 0; k < 10; k++) free(a[k]);
  }
  return 0;
}
