/* A user's own simulation in C on the toolkit's generated functions.

   Reads from stdin: n_agents n_steps dt, then per agent x (px py pz psi; m, m, m, rad) and
   u (v omega; m/s, rad/s). Integrates the inertial motion model (Eq. 4) with explicit Euler
   steps using the generated `motion`, then prints, with 17 significant digits:
     x  k  px py pz psi                 final state of agent k
     A  k  a00 a01 ... a33              motion_jacobian at the final state, row-major
     y  k  range azimuth elevation      radar from agent k to agent k+1 (Eq. 7)
   Build: cc -std=c99 -I<folder> main.c <folder>/platoon_generated.c -lm */
#include <stdio.h>
#include <stdlib.h>
#include "platoon_generated.h"

#define MAX_AGENTS 64

static int eval(int (*f)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int),
                const casadi_real** arg, casadi_real** res) {
  static casadi_int iw[64];
  static casadi_real w[512];
  return f(arg, res, iw, w, 0);
}

int main(void) {
  int n, steps, k, s, r, c;
  double dt;
  casadi_real x[MAX_AGENTS][4], u[MAX_AGENTS][2], xdot[4], jac[16], y[3];
  const casadi_real* arg[8];
  casadi_real* res[8];
  casadi_int sz_arg, sz_res, sz_iw, sz_w;

  /* The static work arrays above must be large enough for every function used. */
  motion_jacobian_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_iw > 64 || sz_w > 512) return 3;
  radar_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_iw > 64 || sz_w > 512) return 3;

  if (scanf("%d %d %lf", &n, &steps, &dt) != 3 || n < 1 || n > MAX_AGENTS) return 2;
  for (k = 0; k < n; ++k)
    if (scanf("%lf %lf %lf %lf %lf %lf", &x[k][0], &x[k][1], &x[k][2], &x[k][3],
              &u[k][0], &u[k][1]) != 6) return 2;

  for (s = 0; s < steps; ++s)
    for (k = 0; k < n; ++k) {
      arg[0] = x[k]; arg[1] = u[k]; res[0] = xdot;
      if (eval(motion, arg, res)) return 1;
      for (r = 0; r < 4; ++r) x[k][r] += dt * xdot[r];
    }

  for (k = 0; k < n; ++k) {
    printf("x %d", k);
    for (r = 0; r < 4; ++r) printf(" %.17g", x[k][r]);
    printf("\n");
  }
  for (k = 0; k < n; ++k) {
    arg[0] = x[k]; arg[1] = u[k]; res[0] = jac;
    if (eval(motion_jacobian, arg, res)) return 1;
    printf("A %d", k);
    for (r = 0; r < 4; ++r)
      for (c = 0; c < 4; ++c) printf(" %.17g", jac[c * 4 + r]); /* CasADi is column-major */
    printf("\n");
  }
  for (k = 0; k + 1 < n; ++k) {
    arg[0] = x[k]; arg[1] = x[k + 1]; res[0] = y;
    if (eval(radar, arg, res)) return 1;
    printf("y %d %.17g %.17g %.17g\n", k, y[0], y[1], y[2]);
  }
  return 0;
}
