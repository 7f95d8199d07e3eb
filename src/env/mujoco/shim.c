// Field access for ara3c's MuJoCo binding (src/env/mujoco/ffi.rs). mjModel and mjData are C
// structs of a few hundred fields whose layout changes between MuJoCo versions; rather than
// restating that layout in Rust, these accessors are compiled against the headers of the very
// MuJoCo the build fetched, so the compiler computes every offset. They only read struct
// fields: the library's functions are loaded at run time (libloading), so a binary built here
// starts, and names what is missing, on a machine without the library.
#include <mujoco/mujoco.h>

// Sizes, in this order: nq, nv, nu, na, nbody, ngeom, njnt, nmocap.
void ara3c_mj_sizes(const mjModel* m, int* out) {
  out[0] = m->nq;
  out[1] = m->nv;
  out[2] = m->nu;
  out[3] = m->na;
  out[4] = m->nbody;
  out[5] = m->ngeom;
  out[6] = m->njnt;
  out[7] = m->nmocap;
}

double ara3c_mj_timestep(const mjModel* m) { return m->opt.timestep; }
mjtNum* ara3c_mj_gravity(mjModel* m) { return m->opt.gravity; }
mjtNum* ara3c_mj_qpos0(mjModel* m) { return m->qpos0; }
mjtNum* ara3c_mj_body_mass(mjModel* m) { return m->body_mass; }
mjtNum* ara3c_mj_body_inertia(mjModel* m) { return m->body_inertia; }
mjtNum* ara3c_mj_geom_friction(mjModel* m) { return m->geom_friction; }
mjtNum* ara3c_mj_dof_damping(mjModel* m) { return m->dof_damping; }
mjtNum* ara3c_mj_actuator_gear(mjModel* m) { return m->actuator_gear; }
mjtNum* ara3c_mj_actuator_ctrlrange(mjModel* m) { return m->actuator_ctrlrange; }
const mjtByte* ara3c_mj_actuator_ctrllimited(const mjModel* m) { return m->actuator_ctrllimited; }

mjtNum* ara3c_mj_qpos(mjData* d) { return d->qpos; }
mjtNum* ara3c_mj_qvel(mjData* d) { return d->qvel; }
mjtNum* ara3c_mj_act(mjData* d) { return d->act; }
mjtNum* ara3c_mj_ctrl(mjData* d) { return d->ctrl; }
mjtNum* ara3c_mj_xfrc_applied(mjData* d) { return d->xfrc_applied; }
mjtNum* ara3c_mj_xpos(mjData* d) { return d->xpos; }
mjtNum* ara3c_mj_cfrc_ext(mjData* d) { return d->cfrc_ext; }
double ara3c_mj_time(const mjData* d) { return d->time; }
// How many warnings MuJoCo raised on this data, all kinds together (mjWARN_BADQACC among
// them): one call per step, on the stepping hot path.
int ara3c_mj_warning_total(const mjData* d) {
  int total = 0;
  for (int i = 0; i < mjNWARNING; i++) total += d->warning[i].number;
  return total;
}
