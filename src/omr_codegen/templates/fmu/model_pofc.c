/*
 * omr_codegen's POFC controller model for the FMI runtime. The controller is sampled
 * at T_s: after the master sets the inputs for sample k, the outputs are u_k (direct
 * feedthrough, computed on a copy of the state; for sample 0 already in Initialization
 * Mode); fmi2DoStep then executes sample k, advancing the observer to k + 1. Between
 * samples the last command is held; w depends on the state only.
 * Copied unchanged into sources/.
 */
#include <math.h>

#include "omr_fmu.h"
#include "omr_pofc.c" /* the generated controller, unchanged, its functions prefixed (omr_fmu.h) */

/* The measured and reference pose at the inputs, in the controller's real type. */
typedef struct omr_poses {
    omr_real q[3];
    omr_real q_d[3];
} omr_poses;

static omr_poses omr_read_inputs(const omr_instance *m) {
    omr_poses p;
    p.q[0] = (omr_real)m->r[OMR_VR_x];
    p.q[1] = (omr_real)m->r[OMR_VR_y];
    p.q[2] = (omr_real)m->r[OMR_VR_theta];
    p.q_d[0] = (omr_real)m->r[OMR_VR_x_d];
    p.q_d[1] = (omr_real)m->r[OMR_VR_y_d];
    p.q_d[2] = (omr_real)m->r[OMR_VR_theta_d];
    return p;
}

void omr_model_reset(omr_instance *m) {
    int i;
    omr_pofc_init(&m->data.ctrl);
    for (i = 0; i < OMR_NU; ++i) {
        m->data.u[i] = 0.0;
    }
    m->data.sample = 0;
}

fmi2Status omr_model_start(omr_instance *m) {
    omr_model_reset(m);
    return fmi2OK;
}

void omr_model_outputs(omr_instance *m) {
    omr_real u[OMR_NU], w[3];
    int i;
    if ((m->state & (OMR_INITIALIZATION | OMR_STEP_COMPLETE)) && omr_at_sample(m)) {
        omr_pofc probe = m->data.ctrl;
        omr_poses p = omr_read_inputs(m);
        if (omr_pofc_step(&probe, p.q, p.q_d, u) != OMR_OK) {
            for (i = 0; i < OMR_NU; ++i) {
                u[i] = 0.0;
            }
        }
    } else {
        for (i = 0; i < OMR_NU; ++i) {
            u[i] = m->data.u[i];
        }
    }
    omr_pofc_disturbance(&m->data.ctrl, w);
    for (i = 0; i < OMR_NU; ++i) {
        m->r[omr_u_vr[i]] = u[i];
    }
    m->r[OMR_VR_w_x] = w[0];
    m->r[OMR_VR_w_y] = w[1];
    m->r[OMR_VR_w_theta] = w[2];
}

fmi2Status omr_model_check_step(omr_instance *m, double t, double h) {
    return omr_sampled_check_step(m, t, h);
}

fmi2Status omr_model_do_step(omr_instance *m, double t, double h) {
    omr_poses p = omr_read_inputs(m);
    while (omr_sample_due(m, t + h)) {
        if (omr_pofc_step(&m->data.ctrl, p.q, p.q_d, m->data.u) != OMR_OK) {
            omr_log(m, fmi2Error, "omr_pofc_step refused its inputs at t = %g", t);
            return fmi2Error;
        }
        m->data.sample += 1;
    }
    return fmi2OK;
}
