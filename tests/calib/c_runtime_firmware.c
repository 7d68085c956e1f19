/* A firmware-shaped program for the Cortex-M4 build test: every runtime entry point used
 * once, so the linker keeps them and the call graph has them all under main. */
#include "spfinger_params.h"
volatile float g_in[3], g_out[3];
volatile int g_rc;
static const float wp[5][3] = {{0, -30, 80}, {0, -40, 80}, {0, -40, 70}, {0, -30, 70}, {0, -30, 80}};
int main(void) {
  spf_paper pl; spf_joint_plan jp; spf_backlash bl = {{0, 0, 0}, 0};
  float m[3], X[3], J[9], md[3], s, q[5], j[3];
  int k;
  m[0] = g_in[0]; m[1] = g_in[1]; m[2] = g_in[2];
  spf_backlash_joint(&bl, m, j);
  g_rc = spfinger_fk_jac_f(j, X, J);
  g_rc += spf_paper_init(&pl, wp, 5, 10.0f);
  g_rc += spf_paper_step(&pl, j, X, J, md, &s);
  g_rc += spf_joints_from_tip(X, q);
  g_rc += spf_motors_from_tip(X, md);
  g_rc += spf_joints_from_motors(m, q);
  g_rc += spf_joint_plan_min(&jp, m, q, 0.01f, 1000);
  g_rc += spf_joint_plan_point(&jp, 1, md);
  for (k = 0; k < 3; ++k) g_out[k] = md[k];
  for (;;) {}
}
