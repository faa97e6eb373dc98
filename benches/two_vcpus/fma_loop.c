// What two vCPUs give to work that shares no data: ten independent chains
// of 256-bit FMAs in registers, timed. Run one copy per vCPU at once, and
// one after the other, and compare (docs/performance.md, 2026-12-22):
//   gcc -O2 -mavx2 -mfma -o /tmp/fma_loop benches/two_vcpus/fma_loop.c
//   taskset -c 0 /tmp/fma_loop; taskset -c 1 /tmp/fma_loop
//   taskset -c 0 /tmp/fma_loop & taskset -c 1 /tmp/fma_loop; wait
#include <immintrin.h>
#include <stdio.h>
#include <time.h>
int main(int argc,char**argv){
  __m256d a[10]; for(int i=0;i<10;i++) a[i]=_mm256_set1_pd(1.0+i*1e-9);
  __m256d m=_mm256_set1_pd(0.9999999), c=_mm256_set1_pd(1e-7);
  struct timespec t0,t1; clock_gettime(CLOCK_MONOTONIC,&t0);
  for(long k=0;k<400000000L;k++){ for(int i=0;i<10;i++) a[i]=_mm256_fmadd_pd(a[i],m,c); }
  clock_gettime(CLOCK_MONOTONIC,&t1);
  double s=0; for(int i=0;i<10;i++){double b[4]; _mm256_storeu_pd(b,a[i]); s+=b[0];}
  printf("%.3f s (%g)\n",(t1.tv_sec-t0.tv_sec)+1e-9*(t1.tv_nsec-t0.tv_nsec),s);
}
