/* Batched MuJoCo (C engine) steps for jaxprior's envs: see jaxprior/envs/cphysics.py.
 *
 * One call steps every world of a batched env step on MuJoCo's batch thread pool (mjbatch.h:
 * mjb_apply runs a function per simulation on the pool's threads, each with its own mjData).
 * The physics state of a world travels in and out as its mjSTATE_INTEGRATION row (float64), so the
 * env state stays a pure JAX value; float32 copies of qpos/qvel travel beside it, and an entry of
 * those that differs from the row rounded to float32 was edited on the JAX side (a reset's start
 * pose, a test's displaced object) and replaces the row's value.
 *
 * Two kernels:
 *   cp_excavator_step: the excavator's control step (jaxprior/envs/excavator/env.py): per physics
 *     substep the hydraulic servo reference (the law of ExcavatorEnv.step's `substep`, kept in step
 *     with it by tests/test_cphysics.py), mj_step, then the per-object, ground and self contact
 *     penetration minima from the substep's contacts and the actuator power; after the last
 *     substep the separations of the pairs whose contact event is ongoing (mj_geomDistance).
 *   cp_frames_step: n mj_step calls with a fixed control (the humanoid), then the fields the
 *     observation reads; n = 0 runs mj_forward (a reset's derived fields).
 * A world whose physics MuJoCo rejects (its bad-qpos/qvel/qacc warnings rise: MuJoCo would reset
 * it silently) stops stepping and returns NaN qpos/qvel, which the env's NaN guard turns into a
 * physics failure, as it does for a diverged MJX world.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mujoco.h>
#include <mujoco/mjbatch.h>

typedef struct {
  mjModel* m;
  mjBatch* b;
  int nsim;
  int nstate;
} cp_handle;

/* MuJoCo writes warnings it has no handler for to MUJOCO_LOG.TXT in the working directory; a diverging
 * world's are counted in mjData.warning, which the kernels read, so their text is dropped instead. */
static void cp_quiet_warning(const char* msg) { (void)msg; }

void* cp_make(const void* mjb, long size, int nsim, int nthread, char* err, int errsz) {
  if (!mju_user_warning) mju_user_warning = cp_quiet_warning;
  mjModel* m = mj_loadModelBuffer(mjb, (mjtSize)size);
  if (!m) {
    if (err && errsz) strncpy(err, "mj_loadModelBuffer failed", errsz - 1);
    return NULL;
  }
  mjBatchConfig cfg;
  mjb_defaultConfig(&cfg);
  cfg.nthread = nthread;
  cfg.persistent = 0;
  mjBatch* b = mjb_makeBatch(m, nsim, &cfg, err, errsz);
  if (!b) {
    mj_deleteModel(m);
    return NULL;
  }
  cp_handle* h = (cp_handle*)calloc(1, sizeof(cp_handle));
  h->m = m;
  h->b = b;
  h->nsim = nsim;
  h->nstate = mjb_nstate(b);
  return h;
}

void cp_free(void* hv) {
  cp_handle* h = (cp_handle*)hv;
  if (!h) return;
  mjb_deleteBatch(h->b);
  mj_deleteModel(h->m);
  free(h);
}

int cp_nstate(void* hv) { return ((cp_handle*)hv)->nstate; }
int cp_nthread(void* hv) { return mjb_nthread(((cp_handle*)hv)->b); }

static int bad_warnings(const mjData* d) {
  return d->warning[mjWARN_BADQPOS].number + d->warning[mjWARN_BADQVEL].number +
         d->warning[mjWARN_BADQACC].number;
}

/* float32 copies edited on the JAX side replace the row's values */
static void apply_edits(const mjModel* m, mjData* d, const float* qpos32, const float* qvel32) {
  for (int i = 0; i < m->nq; i++)
    if ((float)d->qpos[i] != qpos32[i]) d->qpos[i] = qpos32[i];
  for (int i = 0; i < m->nv; i++)
    if ((float)d->qvel[i] != qvel32[i]) d->qvel[i] = qvel32[i];
}

static void write_common(const mjModel* m, mjData* d, int sim, int failed, double* state_out,
                         float* qpos_out, float* qvel_out, float* ctrl_out) {
  int nq = m->nq, nv = m->nv;
  if (failed) {
    for (int i = 0; i < nq; i++) d->qpos[i] = NAN;
    for (int i = 0; i < nv; i++) d->qvel[i] = NAN;
  }
  int nstate = mj_stateSize(m, mjSTATE_INTEGRATION);
  mj_getState(m, d, state_out + (long)sim * nstate, mjSTATE_INTEGRATION);
  for (int i = 0; i < nq; i++) qpos_out[(long)sim * nq + i] = (float)d->qpos[i];
  for (int i = 0; i < nv; i++) qvel_out[(long)sim * nv + i] = (float)d->qvel[i];
  for (int i = 0; i < m->nu; i++) ctrl_out[(long)sim * m->nu + i] = (float)d->ctrl[i];
}

/* ------------------------------------------------------------------ excavator */

typedef struct {
  /* constants */
  int n_physics;
  double dt;
  double alpha[4], amax[4], emax[4], ff[4], lo[4], hi[4];
  int qadr[4], dadr[4];
  int n_objects;
  const int* g_arm;     /* (ngeom) 1: arm geom */
  const int* g_obj;     /* (ngeom) object index or -1 */
  const int* g_ground;  /* (ngeom) */
  const int* g_bucket;  /* (ngeom) */
  const int* g_machine; /* (ngeom) */
  int n_pairs;          /* candidate pairs for the separation of ongoing events */
  const int* pairs;     /* (n_pairs, 3): slot (object index, n_objects: ground, n_objects+1: self), g1, g2 */
  double distmax;
  /* per-world inputs (nsim rows) */
  const double* state_in; /* (nsim, nstate) */
  const float* qpos32;    /* (nsim, nq) */
  const float* qvel32;    /* (nsim, nv) */
  const float* q_ref;     /* (nsim, 4) */
  const float* v_ref;     /* (nsim, 4) */
  const float* v_cmd;     /* (nsim, 4) */
  const float* ongoing;   /* (nsim, n_objects + 2) */
  /* per-world outputs */
  double* state_out;
  float* qpos_out;
  float* qvel_out;
  float* q_ref_out;
  float* v_ref_out;
  float* d_min;    /* (nsim, n_objects + 2): penetration minimum over the substeps (1e3 if none) */
  float* d_last;   /* (nsim, n_objects + 2): separation after the last substep where ongoing */
  float* power;    /* (nsim, 2): summed driving, overrunning joint power */
  float* com;      /* (nsim, nbody, 3): subtree COMs (of the last substep's positions, as mjx.step's) */
  float* failed;   /* (nsim) */
  float* ctrl_out; /* (nsim, nu) */
} exc_args;

static double clampd(double x, double a, double b) { return fmin(fmax(x, a), b); }

static void exc_world(const mjModel* m, mjData* d, int sim, void* argv) {
  const exc_args* a = (const exc_args*)argv;
  int nstate = mj_stateSize(m, mjSTATE_INTEGRATION);
  int nslot = a->n_objects + 2;
  mj_setState(m, d, a->state_in + (long)sim * nstate, mjSTATE_INTEGRATION);
  apply_edits(m, d, a->qpos32 + (long)sim * m->nq, a->qvel32 + (long)sim * m->nv);

  double q_ref[4], v_ref[4], v_cmd[4];
  for (int j = 0; j < 4; j++) {
    q_ref[j] = a->q_ref[sim * 4 + j];
    v_ref[j] = a->v_ref[sim * 4 + j];
    v_cmd[j] = a->v_cmd[sim * 4 + j];
  }
  float* dmin = a->d_min + (long)sim * nslot;
  for (int k = 0; k < nslot; k++) dmin[k] = 1e3f;
  double pdrive = 0, pover = 0;
  int failed = 0;
  double dt = a->dt;

  for (int s = 0; s < a->n_physics && !failed; s++) {
    for (int j = 0; j < 4; j++) {
      double dv = clampd(a->alpha[j] * (v_cmd[j] - v_ref[j]), -a->amax[j] * dt, a->amax[j] * dt);
      v_ref[j] += dv;
      double q = d->qpos[a->qadr[j]];
      double r = clampd(q_ref[j] + v_ref[j] * dt, q - a->emax[j], q + a->emax[j]);
      r = clampd(r, a->lo[j], a->hi[j]);
      q_ref[j] = r;
      int pushing_out = (r >= a->hi[j] && v_ref[j] > 0) || (r <= a->lo[j] && v_ref[j] < 0);
      d->ctrl[j] = r + a->ff[j] * (pushing_out ? 0.0 : v_ref[j]);
    }
    int w0 = bad_warnings(d);
    mj_step(m, d);
    if (bad_warnings(d) != w0) {
      failed = 1;
      break;
    }
    for (int c = 0; c < d->ncon; c++) {
      const mjContact* con = d->contact + c;
      int g1 = con->geom[0], g2 = con->geom[1];
      float dist = (float)con->dist;
      int arm1 = a->g_arm[g1], arm2 = a->g_arm[g2];
      if (arm1 || arm2) {
        int other = arm1 ? g2 : g1;
        int obj = a->g_obj[other];
        if (obj >= 0 && dist < dmin[obj]) dmin[obj] = dist;
        if (a->g_ground[other] && dist < dmin[a->n_objects]) dmin[a->n_objects] = dist;
      }
      if ((a->g_bucket[g1] && a->g_machine[g2]) || (a->g_bucket[g2] && a->g_machine[g1]))
        if (dist < dmin[a->n_objects + 1]) dmin[a->n_objects + 1] = dist;
    }
    for (int j = 0; j < 4; j++) {
      double p = d->qfrc_actuator[a->dadr[j]] * d->qvel[a->dadr[j]];
      if (p > 0) pdrive += p; else pover -= p;
    }
  }

  /* separations of ongoing events that no substep renewed (the release test of the hysteresis) */
  float* dlast = a->d_last + (long)sim * nslot;
  const float* ongoing = a->ongoing + (long)sim * nslot;
  for (int k = 0; k < nslot; k++) dlast[k] = 1e3f;
  if (!failed) {
    for (int p = 0; p < a->n_pairs; p++) {
      int slot = a->pairs[3 * p];
      if (ongoing[slot] > 0 && !(dmin[slot] < 0)) {
        double dd = mj_geomDistance(m, d, a->pairs[3 * p + 1], a->pairs[3 * p + 2], a->distmax, NULL);
        if ((float)dd < dlast[slot]) dlast[slot] = (float)dd;
      }
    }
  }
  for (int j = 0; j < 4; j++) {
    a->q_ref_out[sim * 4 + j] = (float)q_ref[j];
    a->v_ref_out[sim * 4 + j] = (float)v_ref[j];
  }
  a->power[sim * 2] = (float)pdrive;
  a->power[sim * 2 + 1] = (float)pover;
  for (int i = 0; i < 3 * m->nbody; i++) a->com[(long)sim * 3 * m->nbody + i] = (float)d->subtree_com[i];
  a->failed[sim] = (float)failed;
  write_common(m, d, sim, failed, a->state_out, a->qpos_out, a->qvel_out, a->ctrl_out);
}

static int run(cp_handle* h, mjfBatchFunc f, void* arg, float* failed) {
  int nfail = mjb_apply(h->b, NULL, h->nsim, f, arg, 0);
  if (nfail) {
    const int* status = mjb_status(h->b);
    for (int i = 0; i < h->nsim; i++)
      if (status[i]) failed[i] = 1.0f;
  }
  return nfail;
}

int cp_excavator_step(void* hv, exc_args* a) {
  cp_handle* h = (cp_handle*)hv;
  return run(h, exc_world, a, a->failed);
}

/* ------------------------------------------------------------------ fixed-control frames */

typedef struct {
  int n_frames;
  const double* state_in;
  const float* qpos32;
  const float* qvel32;
  const float* ctrl;     /* (nsim, nu) */
  double* state_out;
  float* qpos_out;
  float* qvel_out;
  int n_fields;          /* extra mjData fields copied out (float32), after the last mj_step */
  const long* field_off; /* (n_fields) byte offset of the field in mjData's buffer arena: see below */
  const int* field_size; /* (n_fields) mjtNum entries */
  float** field_out;     /* (n_fields) (nsim, size) */
  float* failed;
  float* ctrl_out;
} frames_args;

/* the extra fields are named by index (see cphysics.py FRAME_FIELDS) */
static const mjtNum* frame_field(const mjModel* m, const mjData* d, int which) {
  switch (which) {
    case 0: return d->cinert;
    case 1: return d->cvel;
    case 2: return d->qfrc_actuator;
    case 3: return d->cfrc_ext;
    case 4: return d->xpos;
    case 5: return d->xquat;
    case 6: return d->geom_xpos;
    case 7: return d->subtree_com;
    case 8: return d->actuator_force;
    case 9: return d->qacc;
    default: return NULL;
  }
}

static void frames_world(const mjModel* m, mjData* d, int sim, void* argv) {
  const frames_args* a = (const frames_args*)argv;
  int nstate = mj_stateSize(m, mjSTATE_INTEGRATION);
  mj_setState(m, d, a->state_in + (long)sim * nstate, mjSTATE_INTEGRATION);
  apply_edits(m, d, a->qpos32 + (long)sim * m->nq, a->qvel32 + (long)sim * m->nv);
  for (int i = 0; i < m->nu; i++) d->ctrl[i] = a->ctrl[(long)sim * m->nu + i];
  int failed = 0;
  if (a->n_frames == 0) mj_forward(m, d); /* a reset: the derived fields of the given state */
  for (int s = 0; s < a->n_frames; s++) {
    int w0 = bad_warnings(d);
    mj_step(m, d);
    if (bad_warnings(d) != w0) {
      failed = 1;
      break;
    }
  }
  for (int f = 0; f < a->n_fields; f++) {
    const mjtNum* src = frame_field(m, d, (int)a->field_off[f]);
    int n = a->field_size[f];
    float* dst = a->field_out[f] + (long)sim * n;
    for (int i = 0; i < n; i++) dst[i] = failed ? NAN : (float)src[i];
  }
  a->failed[sim] = (float)failed;
  write_common(m, d, sim, failed, a->state_out, a->qpos_out, a->qvel_out, a->ctrl_out);
}

int cp_frames_step(void* hv, frames_args* a) {
  cp_handle* h = (cp_handle*)hv;
  return run(h, frames_world, a, a->failed);
}
