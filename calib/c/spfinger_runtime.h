/* spfinger's controller runtime for a microcontroller: M2Q, Q2M, X2Q/IK, the paper's
 * Algorithm 1 (its minimum duration computed directly) and Algorithm 2 (RMRC with its
 * uniform speed scaling and the 0.1 mm waypoint test), the Hall and backlash corrections.
 *
 * Single precision, no heap, every loop bounded. It is appended to a generated header that
 * defines the finger's constants (SPF_*) and spfinger_fk_jac_f (X and J = dX/dM): include
 * that header, not this file. The C mirrors spfinger.kinematics.single (the one-pose maps)
 * and spfinger.planners (task.PaperPlanner, control.motor_velocities, joint.plan_min_duration,
 * drive_model.BacklashState) line by line; the tests check it against them under gcc.
 *
 * Units: motors rad, mm, mm; joints rad (q1, q2, q3, q4, beta); fingertip mm, base frame.
 * Return codes: 0 success; 1..4 the loop that cannot close; SPF_E_* below.
 */

#define SPF_E_WORKSPACE 5   /* the fingertip point is outside the workspace */
#define SPF_E_LIMITS    6   /* the motors it needs are outside their limits */
#define SPF_E_SINGULAR  7   /* J cannot be inverted */
#define SPF_E_PLAN      8   /* no joint-space plan within the step budget */
#define SPF_E_ARGS      9   /* bad arguments (too many waypoints, speed <= 0, ...) */

#define SPF_TWO_PI 6.283185307179586f

static void spf_rot(int about_y, float c, float s, const float v[3], float out[3]) {
  float a = v[0], b = v[1], d = v[2];
  if (about_y) { out[0] = c * a + s * d; out[1] = b; out[2] = c * d - s * a; }
  else { out[0] = a; out[1] = c * b - s * d; out[2] = s * b + c * d; }
}

static float spf_dot(const float a[3], const float b[3]) {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static void spf_cross(const float a[3], const float b[3], float out[3]) {
  float x = a[1] * b[2] - a[2] * b[1], y = a[2] * b[0] - a[0] * b[2],
        z = a[0] * b[1] - a[1] * b[0];
  out[0] = x; out[1] = y; out[2] = z;
}

/* v in joint j's axis frame: Q^T v (Q by rows) */
static void spf_in(int j, const float v[3], float out[3]) {
  const float (*Q)[3] = SPF_Q[j];
  float x = v[0], y = v[1], z = v[2];
  if (!SPF_TILTED[j]) { out[0] = x; out[1] = y; out[2] = z; return; }
  out[0] = Q[0][0] * x + Q[1][0] * y + Q[2][0] * z;
  out[1] = Q[0][1] * x + Q[1][1] * y + Q[2][1] * z;
  out[2] = Q[0][2] * x + Q[1][2] * y + Q[2][2] * z;
}

/* v turned (cos c, sin s) about joint j's axis (j: q1, q2, beta, q3, q4) */
static void spf_turn(int j, float c, float s, const float v[3], float out[3]) {
  float w[3];
  const float (*Q)[3] = SPF_Q[j];
  if (!SPF_TILTED[j]) { spf_rot(j == 0, c, s, v, out); return; }
  spf_in(j, v, w);
  spf_rot(j == 0, c, s, w, w);
  out[0] = spf_dot(Q[0], w); out[1] = spf_dot(Q[1], w); out[2] = spf_dot(Q[2], w);
}

/* theta with |U - Rx(theta) V| = l on branch sign; returns 0 when the loop cannot close */
static int spf_loop(const float U[3], const float V[3], float l, int sign, float* theta) {
  float A = U[2] * V[1] - U[1] * V[2];
  float B = U[1] * V[1] + U[2] * V[2];
  float C = U[0] * V[0] - 0.5f * (spf_dot(U, U) + spf_dot(V, V) - l * l);
  float R = sqrtf(A * A + B * B), ratio, t;
  if (!(R > 0.0f)) return 0;
  ratio = -C / R;
  if (!(fabsf(ratio) <= 1.0f)) return 0;
  t = atan2f(A, B) + (float)sign * acosf(ratio);
  if (t > 3.14159265f) t -= SPF_TWO_PI;
  else if (t <= -3.14159265f) t += SPF_TWO_PI;
  *theta = t;
  return 1;
}

/* d theta along dU (implicit function theorem on |U - Rx(theta) V|^2 = l^2) */
static float spf_loop_rate(const float U[3], const float dU[3], const float V[3], float th) {
  float c = cosf(th), s = sinf(th), RV[3], W[3], K[3];
  spf_rot(0, c, s, V, RV);
  W[0] = U[0] - RV[0]; W[1] = U[1] - RV[1]; W[2] = U[2] - RV[2];
  K[0] = 0.0f; K[1] = -V[2]; K[2] = V[1];
  spf_rot(0, c, s, K, K);
  return spf_dot(W, dU) / spf_dot(W, K);
}

/* loop 4 and the distal chain: q4, the tip p in the proximal frame, dp/dq3 (may be 0) */
static int spf_distal(float q3, float* q4, float p[3], float dp[3]) {
  float c3 = cosf(q3), s3 = sinf(q3), RDE[3], U[3], GH[3], k[3], dU[3], w2[3], w[3], Rw[3];
  float c4, s4, dq4, t[3];
  int i;
  spf_turn(3, c3, -s3, SPF_DE, RDE);
  for (i = 0; i < 3; ++i) U[i] = RDE[i] - SPF_DG[i];
  spf_in(4, U, U);
  spf_in(4, SPF_GH, GH);
  if (!spf_loop(U, GH, SPF_L5, SPF_BRANCH[3], q4)) return 4;
  c4 = cosf(*q4); s4 = sinf(*q4);
  spf_turn(4, c4, s4, SPF_GI, w2);
  for (i = 0; i < 3; ++i) w[i] = w2[i] + SPF_DG[i];
  spf_turn(3, c3, s3, w, Rw);
  for (i = 0; i < 3; ++i) p[i] = Rw[i] + SPF_OD[i];
  if (dp) {
    spf_cross(SPF_N[3], RDE, k);
    k[0] = -k[0]; k[1] = -k[1]; k[2] = -k[2];
    spf_in(4, k, dU);
    dq4 = spf_loop_rate(U, dU, GH, *q4);
    spf_cross(SPF_N[4], w2, t);
    spf_turn(3, c3, s3, t, t);
    spf_cross(SPF_N[3], Rw, dp);
    for (i = 0; i < 3; ++i) dp[i] += dq4 * t[i];
  }
  return 0;
}

/* a proximal-frame vector in the base frame */
static void spf_to_base(float q1, float q2, const float p[3], float out[3]) {
  float w[3];
  spf_turn(1, cosf(q2), sinf(q2), p, w);
  spf_turn(0, cosf(q1), sinf(q1), w, out);
}

/* M2Q: motors (rad, mm, mm) -> joints (q1, q2, q3, q4, beta) rad; 0, or the open loop */
static int spf_joints_from_motors(const float m[3], float q[5]) {
  float q1 = SPF_R * (m[0] - SPF_O[0]), c1 = cosf(q1), s1 = sinf(q1), c2, s2;
  float S[3], U[3], V[3], T[3];
  int i;
  S[0] = SPF_P2[0]; S[1] = SPF_P2[1]; S[2] = SPF_P2[2] + m[1] - SPF_O[1];
  spf_turn(0, c1, -s1, S, U);
  spf_in(1, U, U);
  spf_in(1, SPF_OA, V);
  if (!spf_loop(U, V, SPF_L2, SPF_BRANCH[0], &q[1])) return 1;
  c2 = cosf(q[1]); s2 = sinf(q[1]);
  S[0] = SPF_P3[0]; S[1] = SPF_P3[1]; S[2] = SPF_P3[2] + m[2] - SPF_O[2];
  spf_turn(0, c1, -s1, S, T);
  spf_turn(1, c2, -s2, T, T);
  for (i = 0; i < 3; ++i) U[i] = T[i] - SPF_OA[i];
  spf_in(2, U, U);
  spf_in(2, SPF_AB, V);
  if (!spf_loop(U, V, SPF_L3, SPF_BRANCH[1], &q[4])) return 2;
  spf_turn(2, cosf(q[4]), sinf(q[4]), SPF_AC, T);
  for (i = 0; i < 3; ++i) U[i] = T[i] + SPF_OA[i] - SPF_OD[i];
  spf_in(3, U, U);
  spf_in(3, SPF_DF, V);
  if (!spf_loop(U, V, SPF_L4, SPF_BRANCH[2], &q[2])) return 3;
  q[0] = q1;
  return spf_distal(q[2], &q[3], T, 0);
}

/* Q2M from (q1, q2, beta): the sliders in closed form; 0, or 1/2 when a rod cannot reach */
static int spf_motors_from_joint_angles(float q1, float q2, float beta, float m[3]) {
  float A[3], B[3], t[3], dx, dy, disc;
  spf_to_base(q1, q2, SPF_OA, A);
  spf_turn(2, cosf(beta), sinf(beta), SPF_AB, t);
  spf_to_base(q1, q2, t, B);
  B[0] += A[0]; B[1] += A[1]; B[2] += A[2];
  m[0] = SPF_O[0] + q1 / SPF_R;
  dx = SPF_P2[0] - A[0]; dy = SPF_P2[1] - A[1];
  disc = SPF_L2 * SPF_L2 - dx * dx - dy * dy;
  if (disc < 0.0f) return 1;
  m[1] = SPF_O[1] + A[2] - SPF_P2[2] + SPF_SIDE[0] * sqrtf(disc);
  dx = SPF_P3[0] - B[0]; dy = SPF_P3[1] - B[1];
  disc = SPF_L3 * SPF_L3 - dx * dx - dy * dy;
  if (disc < 0.0f) return 2;
  m[2] = SPF_O[2] + B[2] - SPF_P3[2] + SPF_SIDE[1] * sqrtf(disc);
  return 0;
}

/* Q2M: joints (q1, q2, q3, q4, beta) -> motors; uses q1, q2 and beta */
static int spf_motors_from_joints(const float q[5], float m[3]) {
  return spf_motors_from_joint_angles(q[0], q[1], q[4], m);
}

/* q1, q2 with X = R(n1, q1) R(n2, q2) p (the one-pose IK's closed form) */
static int spf_q1_q2(const float X[3], const float p[3], float* q1, float* q2) {
  const float* n1 = SPF_N[0];
  const float* n2 = SPF_N[1];
  float d = spf_dot(n1, n2), det = 1.0f - d * d, a1 = spf_dot(X, n1), a2 = spf_dot(p, n2);
  float al = (a1 - d * a2) / det, be = (a2 - d * a1) / det, pp = spf_dot(p, p);
  float g2 = (pp - al * al - be * be - 2.0f * d * al * be) / det, g, cr[3], c[3], t[3];
  float best = 1e30f, c1, c2;
  int k, i;
  *q1 = 0.0f; *q2 = 0.0f;
  if (!(g2 >= -1e-5f * pp)) return 0;
  g = sqrtf(g2 > 0.0f ? g2 : 0.0f);
  spf_cross(n1, n2, cr);
  for (k = 0; k < 2; ++k) {
    float sg = k == 0 ? 1.0f : -1.0f;
    for (i = 0; i < 3; ++i) c[i] = al * n1[i] + be * n2[i] + sg * g * cr[i];
    spf_cross(p, c, t);
    c2 = atan2f(spf_dot(t, n2), spf_dot(p, c) - a2 * spf_dot(c, n2));
    spf_cross(c, X, t);
    c1 = atan2f(spf_dot(t, n1), spf_dot(c, X) - spf_dot(c, n1) * a1);
    if (fabsf(c1) < best) { best = fabsf(c1); *q1 = c1; *q2 = c2; }
  }
  return 1;
}

/* 3x3 solve by Cramer's rule, J by columns (J[3*j + i]); 0 when singular */
static int spf_solve3(const float J[9], const float r[3], float x[3]) {
  const float *a = J, *b = J + 3, *c = J + 6;
  float bxc[3], rxc[3], bxr[3], det, scale;
  spf_cross(b, c, bxc);
  det = spf_dot(a, bxc);
  scale = sqrtf(spf_dot(a, a) * spf_dot(b, b) * spf_dot(c, c));
  if (!(fabsf(det) > 1e-7f * scale)) return 0;
  spf_cross(r, c, rxc);
  spf_cross(b, r, bxr);
  x[0] = spf_dot(r, bxc) / det; x[1] = spf_dot(a, rxc) / det; x[2] = spf_dot(a, bxr) / det;
  return 1;
}

/* X2Q: fingertip (mm) -> joints; safeguarded Newton on |X| = |p(q3)| from the table, q1
 * and q2 in closed form, two Newton polishing steps, beta from loop 3 run backwards */
static int spf_joints_from_tip(const float X[3], float q[5]) {
  float dist = sqrtf(spf_dot(X, X)), lo, hi, q3, q4, p[3], dp[3], q1 = 0.0f, q2 = 0.0f, F[3], U[3],
        V[3];
  int i, lo_i = 0, hi_i = SPF_IK_N - 1, it;
  if (!(dist >= SPF_IK_RMIN - 1e-4f && dist <= SPF_IK_RMAX + 1e-4f)) return SPF_E_WORKSPACE;
  if (dist < SPF_IK_RMIN) dist = SPF_IK_RMIN;
  if (dist > SPF_IK_RMAX) dist = SPF_IK_RMAX;
  while (hi_i - lo_i > 1) {          /* radius decreases along the table */
    int mid = (lo_i + hi_i) / 2;
    if (SPF_IK_RADIUS[mid] > dist) lo_i = mid; else hi_i = mid;
  }
  lo = SPF_IK_GRID[lo_i]; hi = SPF_IK_GRID[hi_i];
  q3 = lo + (hi - lo) * (SPF_IK_RADIUS[lo_i] - dist)
       / (SPF_IK_RADIUS[lo_i] - SPF_IK_RADIUS[hi_i]);
  for (it = 0; it < 40; ++it) {
    float r, f, dd, step, nq;
    if (spf_distal(q3, &q4, p, dp)) return SPF_E_WORKSPACE;
    r = sqrtf(spf_dot(p, p));
    f = r - dist;
    if (f > 0.0f) { if (q3 > lo) lo = q3; } else { if (q3 < hi) hi = q3; }
    dd = spf_dot(p, dp) / r;
    step = dd != 0.0f ? q3 - f / dd : 0.5f * (lo + hi);
    nq = (step > lo && step < hi) ? step : 0.5f * (lo + hi);
    if (fabsf(nq - q3) <= 1e-7f || hi - lo <= 1e-7f) { q3 = nq; break; }
    q3 = nq;
  }
  if (spf_distal(q3, &q4, p, dp)) return SPF_E_WORKSPACE;
  if (!spf_q1_q2(X, p, &q1, &q2)) return SPF_E_WORKSPACE;
  for (it = 0; it < 2; ++it) {
    float c1, s1, c2, s2, w[3], Xq[3], J[9], t[3], r[3], step[3];
    if (spf_distal(q3, &q4, p, dp)) return SPF_E_WORKSPACE;
    c1 = cosf(q1); s1 = sinf(q1); c2 = cosf(q2); s2 = sinf(q2);
    spf_turn(1, c2, s2, p, w);
    spf_turn(0, c1, s1, w, Xq);
    spf_cross(SPF_N[0], Xq, J);
    spf_cross(SPF_N[1], w, t);
    spf_turn(0, c1, s1, t, J + 3);
    spf_to_base(q1, q2, dp, J + 6);
    for (i = 0; i < 3; ++i) r[i] = X[i] - Xq[i];
    if (!spf_solve3(J, r, step)) break;
    q1 += step[0]; q2 += step[1]; q3 += step[2];
  }
  if (spf_distal(q3, &q4, p, 0)) return SPF_E_WORKSPACE;
  spf_to_base(q1, q2, p, F);
  for (i = 0; i < 3; ++i) F[i] -= X[i];
  if (spf_dot(F, F) > 1e-6f) return SPF_E_WORKSPACE;     /* > 1e-3 mm: the other side */
  spf_turn(3, cosf(q3), sinf(q3), SPF_DF, F);
  for (i = 0; i < 3; ++i) U[i] = F[i] + SPF_OD[i] - SPF_OA[i];
  spf_in(2, U, U);
  spf_in(2, SPF_AC, V);
  if (!spf_loop(U, V, SPF_L4, SPF_BETA_BRANCH, &q[4])) return SPF_E_WORKSPACE;
  q[0] = q1; q[1] = q2; q[2] = q3; q[3] = q4;
  return 0;
}

/* IK: fingertip -> motors, within the motor limits */
static int spf_motors_from_tip(const float X[3], float m[3]) {
  float q[5];
  int e = spf_joints_from_tip(X, q), k;
  if (e) return e;
  e = spf_motors_from_joints(q, m);
  if (e) return SPF_E_WORKSPACE;
  for (k = 0; k < 3; ++k)
    if (!(m[k] >= SPF_LIM[k][0] - 1e-5f && m[k] <= SPF_LIM[k][1] + 1e-5f)) return SPF_E_LIMITS;
  return 0;
}

/* ---- readings: the Hall correction of m1 and the joints' backlash ----------------------- */

/* the abduction motor's position from its reading: r - S sin(2 pi r/P) - C cos(2 pi r/P) */
static float spf_m1_from_reading(float reading) {
#if SPFINGER_HAS_HALL
  float w = SPF_TWO_PI * reading / SPFINGER_M1_HALL_PERIOD;
  return reading - SPFINGER_M1_HALL_SIN * sinf(w) - SPFINGER_M1_HALL_COS * cosf(w);
#else
  return reading;
#endif
}

/* the play operator: the joint stays while the motor crosses its dead band b and follows
 * b/2 behind beyond it (zero it before the first reading: started = 0) */
typedef struct { float y[3]; int started; } spf_backlash;

static void spf_backlash_joint(spf_backlash* st, const float reading[3], float joint[3]) {
  float m[3];
  int k;
  m[0] = spf_m1_from_reading(reading[0]); m[1] = reading[1]; m[2] = reading[2];
  if (!st->started) { for (k = 0; k < 3; ++k) st->y[k] = m[k]; st->started = 1; }
  for (k = 0; k < 3; ++k) {
    float half = 0.5f * SPF_BACKLASH[k];
    if (m[k] - st->y[k] > half) st->y[k] = m[k] - half;
    else if (m[k] - st->y[k] < -half) st->y[k] = m[k] + half;
    joint[k] = st->y[k];
  }
}

/* ---- Algorithm 2: RMRC ----------------------------------------------------------------- */

/* motor velocities for fingertip velocity xdot: J^-1 xdot (the paper's), a motor at a limit
 * may only move back inside, one factor scales all so none exceeds its speed limit */
static int spf_motor_velocities(const float J[9], const float xdot[3], const float m[3],
                                float mdot[3], float* scale) {
  float ratio = 0.0f;
  int k;
  if (!spf_solve3(J, xdot, mdot)) return SPF_E_SINGULAR;
  for (k = 0; k < 3; ++k) {
    float r;
    if ((m[k] <= SPF_LIM[k][0] && mdot[k] < 0.0f) || (m[k] >= SPF_LIM[k][1] && mdot[k] > 0.0f))
      mdot[k] = 0.0f;
    r = fabsf(mdot[k]) / SPF_VMAX[k];
    if (r > ratio) ratio = r;
  }
  *scale = ratio <= 1.0f ? 1.0f : 1.0f / ratio;
  for (k = 0; k < 3; ++k) mdot[k] *= *scale;
  return 0;
}

typedef struct {
  const float (*waypoints)[3];
  int n;
  int k;          /* the waypoint steered to */
  float speed;    /* mm/s */
} spf_paper;

static int spf_paper_init(spf_paper* pl, const float (*waypoints)[3], int n, float speed) {
  if (n < 2 || n > SPF_MAX_WAYPOINTS || !(speed > 0.0f)) return SPF_E_ARGS;
  pl->waypoints = waypoints; pl->n = n; pl->k = 1; pl->speed = speed;
  return 0;
}

/* one control period: 1 and mdot to command; 0 when the last waypoint is reached; or an
 * SPF_E_* error. X, J: spfinger_fk_jac_f at the (corrected) readings m. */
static int spf_paper_step(spf_paper* pl, const float m[3], const float X[3], const float J[9],
                          float mdot[3], float* scale) {
  float E[3], norm, xdot[3];
  int i, e;
  for (;;) {
    for (i = 0; i < 3; ++i) E[i] = pl->waypoints[pl->k][i] - X[i];
    if (!(fabsf(E[0]) <= SPF_TOLERANCE_MM && fabsf(E[1]) <= SPF_TOLERANCE_MM
          && fabsf(E[2]) <= SPF_TOLERANCE_MM)) break;
    if (++pl->k >= pl->n) return 0;
  }
  norm = sqrtf(spf_dot(E, E));
  for (i = 0; i < 3; ++i) xdot[i] = E[i] / norm * pl->speed;
  e = spf_motor_velocities(J, xdot, m, mdot, scale);
  return e ? -e : 1;
}

/* ---- Algorithm 1: a straight line in joint space, its minimum duration directly ---------- */

typedef struct {
  float q0[5];
  float dq[5];
  int n;          /* steps of dt: the move takes n*dt */
} spf_joint_plan;

/* the motors at step k (0..n) of the plan */
static int spf_joint_plan_point(const spf_joint_plan* pl, int k, float m[3]) {
  float f = (float)k / (float)pl->n;
  return spf_motors_from_joint_angles(pl->q0[0] + f * pl->dq[0], pl->q0[1] + f * pl->dq[1],
                                      pl->q0[4] + f * pl->dq[4], m);
}

static int spf__plan_feasible(spf_joint_plan* pl, int n, float dt) {
  float prev[3], cur[3];
  int k, i;
  pl->n = n;
  if (spf_joint_plan_point(pl, 0, prev)) return 0;
  for (k = 1; k <= n; ++k) {
    if (spf_joint_plan_point(pl, k, cur)) return 0;
    for (i = 0; i < 3; ++i) {
      if (fabsf(cur[i] - prev[i]) > SPF_VMAX[i] * dt * (1.0f + 1e-5f)) return 0;
      prev[i] = cur[i];
    }
  }
  return 1;
}

/* plan the move from motors m_cur to joints q_goal at period dt: n is the smallest step
 * count (to within one) for which no step exceeds a motor's speed limit; n <= n_max */
static int spf_joint_plan_min(spf_joint_plan* pl, const float m_cur[3], const float q_goal[5],
                              float dt, int n_max) {
  float rate = 0.0f, prev[3], cur[3];
  int k, i, n, e = spf_joints_from_motors(m_cur, pl->q0);
  if (e) return -e;
  for (i = 0; i < 5; ++i) pl->dq[i] = q_goal[i] - pl->q0[i];
  pl->n = SPF_RATE_SAMPLES;            /* the rate bound: |dM/ds| on a sample of the line */
  if (spf_joint_plan_point(pl, 0, prev)) return -SPF_E_PLAN;
  for (k = 1; k <= SPF_RATE_SAMPLES; ++k) {
    if (spf_joint_plan_point(pl, k, cur)) return -SPF_E_PLAN;
    for (i = 0; i < 3; ++i) {
      float r = fabsf(cur[i] - prev[i]) * (float)SPF_RATE_SAMPLES / SPF_VMAX[i];
      if (r > rate) rate = r;
      prev[i] = cur[i];
    }
  }
  n = (int)ceilf(rate / dt - 1e-6f);
  if (n < 1) n = 1;
  if (n > n_max) return -SPF_E_PLAN;
  while (!spf__plan_feasible(pl, n, dt)) {     /* the sample missed a peak */
    if (++n > n_max) return -SPF_E_PLAN;
  }
  while (n > 1 && spf__plan_feasible(pl, n - 1, dt)) --n;
  pl->n = n;
  return n;
}
