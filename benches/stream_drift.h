// The drift of the engine's Verlet sweep and a stand-in for the pair forces on the block
// (one add per particle), shared by benches/stream_passes.c and benches/stream_layout.c:
// reads x y vx vy ax ay, writes them and the half-step velocities hx, hy (which point at the
// block's first half-step slot).
#include <time.h>
#define R __restrict__
static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}
static const double h = 1e-6, hh = 5e-7;
static inline __attribute__((always_inline)) void drift(long b, long e, double *R x,
                                                        double *R y, double *R vx,
                                                        double *R vy, double *R ax,
                                                        double *R ay, double *R hx,
                                                        double *R hy) {
  for (long i = b; i < e; i++) {
    double vhx = vx[i] + hh * ax[i], vhy = vy[i] + hh * ay[i];
    hx[i - b] = vhx; hy[i - b] = vhy;
    x[i] += h * vhx; y[i] += h * vhy;
    vx[i] = vhx + hh * ax[i]; vy[i] = vhy + hh * ay[i];
    ax[i] = 0; ay[i] = 0;
  }
  for (long i = b; i < e; i++) { ax[i] += 1e-3 * x[i]; ay[i] += 1e-3 * y[i]; }
}
