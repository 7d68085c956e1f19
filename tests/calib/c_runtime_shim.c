/* Test shim: the exported header's static functions, given external names for ctypes. */
#include "spfinger_params.h"
int t_fk(const float* m, float* X, float* J) { return spfinger_fk_jac_f(m, X, J); }
int t_m2q(const float* m, float* q) { return spf_joints_from_motors(m, q); }
int t_q2m(const float* q, float* m) { return spf_motors_from_joints(q, m); }
int t_x2q(const float* X, float* q) { return spf_joints_from_tip(X, q); }
int t_ik(const float* X, float* m) { return spf_motors_from_tip(X, m); }
float t_hall(float r) { return spf_m1_from_reading(r); }
void t_backlash(spf_backlash* st, const float* r, float* j) { spf_backlash_joint(st, r, j); }
int t_velocities(const float* J, const float* xdot, const float* m, float* mdot, float* s) {
  return spf_motor_velocities(J, xdot, m, mdot, s);
}
int t_sizeof_paper(void) { return (int)sizeof(spf_paper); }
int t_sizeof_plan(void) { return (int)sizeof(spf_joint_plan); }
int t_sizeof_backlash(void) { return (int)sizeof(spf_backlash); }
int t_paper_init(spf_paper* pl, const float* wp, int n, float speed) {
  return spf_paper_init(pl, (const float (*)[3])wp, n, speed);
}
int t_paper_waypoint(const spf_paper* pl) { return pl->k; }
int t_paper_step(spf_paper* pl, const float* m, const float* X, const float* J, float* mdot,
                 float* scale) {
  return spf_paper_step(pl, m, X, J, mdot, scale);
}
int t_plan_min(spf_joint_plan* pl, const float* m, const float* q, float dt, int n_max) {
  return spf_joint_plan_min(pl, m, q, dt, n_max);
}
int t_plan_point(const spf_joint_plan* pl, int k, float* m) { return spf_joint_plan_point(pl, k, m); }
