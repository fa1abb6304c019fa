/*
 * omr_codegen's RAC controller model for the FMI runtime: sampled at T_s, outputs
 * depend directly on the inputs at a sample (sample 0 already in Initialization Mode)
 * and are held between samples.
 * Copied unchanged into sources/.
 */
#include <math.h>

#include "omr_fmu.h"
#include "omr_rac.c" /* the generated controller, unchanged, its functions prefixed (omr_fmu.h) */

#define OMR_R(vr) ((omr_real)r[OMR_VR_##vr])

static int omr_rac_eval(const omr_instance *m, omr_rac *c, omr_real u[OMR_NU]) {
    const double *r = m->r;
    omr_real q[3] = {OMR_R(x), OMR_R(y), OMR_R(theta)};
    omr_real dq[3] = {OMR_R(vx), OMR_R(vy), OMR_R(omega)};
    omr_real q_d[3] = {OMR_R(x_d), OMR_R(y_d), OMR_R(theta_d)};
    omr_real dq_d[3] = {OMR_R(vx_d), OMR_R(vy_d), OMR_R(omega_d)};
    omr_real ddq_d[3] = {OMR_R(ax_d), OMR_R(ay_d), OMR_R(alpha_d)};
    return omr_rac_step(c, q, dq, q_d, dq_d, ddq_d, u);
}

void omr_model_reset(omr_instance *m) {
    int i;
    omr_rac_init(&m->data.ctrl);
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
    omr_real u[OMR_NU];
    int i;
    if ((m->state & (OMR_INITIALIZATION | OMR_STEP_COMPLETE)) && omr_at_sample(m)) {
        omr_rac probe = m->data.ctrl;
        if (omr_rac_eval(m, &probe, u) != OMR_OK) {
            for (i = 0; i < OMR_NU; ++i) {
                u[i] = 0.0;
            }
        }
    } else {
        for (i = 0; i < OMR_NU; ++i) {
            u[i] = m->data.u[i];
        }
    }
    for (i = 0; i < OMR_NU; ++i) {
        m->r[omr_u_vr[i]] = u[i];
    }
}

fmi2Status omr_model_check_step(omr_instance *m, double t, double h) {
    return omr_sampled_check_step(m, t, h);
}

fmi2Status omr_model_do_step(omr_instance *m, double t, double h) {
    while (omr_sample_due(m, t + h)) {
        if (omr_rac_eval(m, &m->data.ctrl, m->data.u) != OMR_OK) {
            omr_log(m, fmi2Error, "omr_rac_step refused its inputs at t = %g", t);
            return fmi2Error;
        }
        m->data.sample += 1;
    }
    return fmi2OK;
}
