/* One core's memory bandwidth, STREAM-style (copy, triad; best of 6 over 320 MB arrays),
 * for the roofline remarks of BENCHMARKS.md: gcc -O2 benches/stream.c -o /tmp/stream && /tmp/stream */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#define N 40000000
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+1e-9*t.tv_nsec;}
int main(){double *a=malloc(N*8),*b=malloc(N*8),*c=malloc(N*8);
for(long i=0;i<N;i++){a[i]=1;b[i]=2;c[i]=3;}
double best_copy=1e9,best_triad=1e9,best_read=1e9; double s=0;
for(int r=0;r<6;r++){double t=now();for(long i=0;i<N;i++)a[i]=b[i];t=now()-t;if(t<best_copy)best_copy=t;
t=now();for(long i=0;i<N;i++)a[i]=b[i]+3.0*c[i];t=now()-t;if(t<best_triad)best_triad=t;
t=now();for(long i=0;i<N;i++)s+=b[i];t=now()-t;if(t<best_read)best_read=t;}
printf("copy %.1f GB/s (counting 2 arrays), triad %.1f GB/s (3 arrays), read %.1f GB/s  %g\n",2.0*N*8/best_copy/1e9,3.0*N*8/best_triad/1e9,1.0*N*8/best_read/1e9,s);}
