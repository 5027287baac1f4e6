// Two changes of the state's layout, measured on the memory floor of a Verlet step before
// building them into the engine (see benches/stream_passes.c for the
// model: the drift and kick passes of the engine's sweep, blocks of 1024, half-step
// velocities in a ring, a stand-in for the pair forces):
//
//   soa      the engine's layout: x y vx vy ax ay as six f64 arrays, the list build's
//            positions as two f32 arrays read by the kick's rebuild test;
//   pairs    x,y / vx,vy / ax,ay interleaved (three streams instead of six, the layout
//            that would let the pair kernel load a particle's x and y with one load);
//   nocopy   the engine's layout without the f32 build copies: the rebuild test on each
//            particle's displacement over the step instead (what a bound on the distance
//            moved since the build would need), no running maximum;
//   nocopymax  the same with the running maximum such a bound needs.
//
// Every variant runs interleaved with the others, 7 rounds, median per N.
//
//   gcc -O3 -march=native benches/stream_layout.c -o /tmp/stream_layout && /tmp/stream_layout
#include <stdio.h>
#include <stdlib.h>
#include "stream_drift.h"
#define BLOCK 1024
#define ROUNDS 7
// The engine's layout; `copy` says whether the rebuild test reads the f32 build copies
// (else the step's displacement), `max` whether it keeps a running maximum.
static inline __attribute__((always_inline)) int kick(long b, long e, double *R x, double *R y, double *R vx, double *R vy,
                double *R ax, double *R ay, double *R hx, double *R hy, float *R xb,
                float *R yb, int copy, int max, double *mx) {
  int far = 0;
  double m[4] = {0, 0, 0, 0};
  for (long i = b; i < e; i++) {
    double axi = ax[i], ayi = ay[i] - 10;
    ay[i] = ayi;
    double vxi = hx[i - b] + hh * axi, vyi = hy[i - b] + hh * ayi;
    vx[i] = vxi; vy[i] = vyi;
    double xn = x[i] + h * (vxi + hh * axi), yn = y[i] + h * (vyi + hh * ayi);
    double dx = xn - (copy ? xb[i] : x[i]), dy = yn - (copy ? yb[i] : y[i]);
    double d2 = dx * dx + dy * dy;
    far |= !(d2 < 1e9);
    if (max) m[i & 3] = d2 > m[i & 3] ? d2 : m[i & 3];
  }
  for (int l = 0; l < 4; l++) if (m[l] > *mx) *mx = m[l];
  return far;
}
static int block_pairs(long b, long e, double *R xy, double *R v, double *R a, double *R hv,
                       float *R xyb) {
  int far = 0;
  for (long k = 2 * b; k < 2 * e; k++) {
    double vh = v[k] + hh * a[k];
    hv[k - 2 * b] = vh; xy[k] += h * vh; v[k] = vh + hh * a[k]; a[k] = 0;
  }
  for (long k = 2 * b; k < 2 * e; k++) a[k] += 1e-3 * xy[k];
  for (long i = b; i < e; i++) {
    double axi = a[2 * i], ayi = a[2 * i + 1] - 10;
    a[2 * i + 1] = ayi;
    v[2 * i] = hv[2 * (i - b)] + hh * axi; v[2 * i + 1] = hv[2 * (i - b) + 1] + hh * ayi;
    double dx = xy[2 * i] - xyb[2 * i], dy = xy[2 * i + 1] - xyb[2 * i + 1];
    far |= dx * dx + dy * dy > 1e9;
  }
  return far;
}
static const char *names[] = {"soa", "pairs", "nocopy", "nocopymax"};
int main(void) {
  long sizes[] = {10000, 100000, 1000000};
  for (int s = 0; s < 3; s++) {
    long n = sizes[s];
    int reps = (int)(3e8 / n / 10);
    double *a[8];
    for (int k = 0; k < 8; k++) {
      a[k] = aligned_alloc(64, n * 16);
      for (long i = 0; i < 2 * n; i++) a[k][i] = i * 1e-9 + k;
    }
    float *f[2];
    for (int k = 0; k < 2; k++) {
      f[k] = aligned_alloc(64, n * 8);
      for (long i = 0; i < 2 * n; i++) f[k][i] = i * 1e-9 + k;
    }
    double t[4][ROUNDS];
    int far = 0;
    double mx = 0;
    for (int r = 0; r < ROUNDS; r++)
      for (int mode = 0; mode < 4; mode++) {
        double t0 = now();
        for (int rep = 0; rep < reps; rep++)
          for (long b = 0; b < n; b += BLOCK) {
            long e = b + BLOCK < n ? b + BLOCK : n, slot = b & (4 * BLOCK - 1);
            if (mode == 1) {
              far |= block_pairs(b, e, a[0], a[2], a[4], a[6] + 2 * slot, f[0]);
            } else {
              drift(b, e, a[0], a[1], a[2], a[3], a[4], a[5], a[6] + slot, a[7] + slot);
              // Constant flags, so each variant's loop is compiled on its own.
#define KICK(c, m) kick(b, e, a[0], a[1], a[2], a[3], a[4], a[5], a[6] + slot, a[7] + slot, \
                        f[0], f[1], c, m, &mx)
              far |= mode == 0 ? KICK(1, 0) : mode == 2 ? KICK(0, 0) : KICK(0, 1);
            }
          }
        t[mode][r] = (now() - t0) * 1e9 / reps / n;
      }
    for (int mode = 0; mode < 4; mode++) {
      double *v = t[mode];
      for (int i = 0; i < ROUNDS; i++)
        for (int j = i + 1; j < ROUNDS; j++)
          if (v[j] < v[i]) { double x = v[i]; v[i] = v[j]; v[j] = x; }
      printf("N = %7ld %-9s: %.2f ns per particle-step (median of %d; %.2f-%.2f)%s\n", n,
             names[mode], v[ROUNDS / 2], ROUNDS, v[0], v[ROUNDS - 1],
             far && mx < 0 ? "!" : "");
    }
    for (int k = 0; k < 8; k++) free(a[k]);
    for (int k = 0; k < 2; k++) free(f[k]);
  }
  return 0;
}
