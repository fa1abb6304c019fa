/*
 * omr_codegen's plant for Model Exchange: the right-hand side of the equations the Co-
 * Simulation plant steps with RK4 (omr_plant_rhs, lowered from the same terms, with the
 * same saturation, dead band and drive gain), the payload added at payload_time as a
 * time event. The state, the outputs and the parameters' checks are model_plant.c's.
 * Copied unchanged into the Model Exchange plant's sources/.
 */
#include <math.h>

#include "omr_fmu_me.h"

#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif
#if defined(__clang__)
#pragma clang diagnostic ignored "-Wfloat-conversion"
#endif
#include "omr_plant_rhs.h" /* static: defines no symbol of its own */
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

#if omr_plant_rhs_LEN_xdot != OMR_PLANT_NX
#error "config.h's OMR_PLANT_NX differs from the plant's right-hand side"
#endif

fmi2Status omr_me_derivatives(omr_instance *m, double on, double xdot[OMR_ME_NX]) {
    const double *arg[omr_plant_rhs_SZ_ARG];
    double *res[omr_plant_rhs_SZ_RES];
    int iw[omr_plant_rhs_SZ_IW + 1];
    double w[omr_plant_rhs_SZ_W + 1];
    double p[OMR_PLANT_NP], u[OMR_NU];
    int i;
    for (i = 0; i < OMR_PLANT_NP; ++i) {
        p[i] = m->r[omr_plant_param_vr[i]];
    }
    for (i = 0; i < OMR_NU; ++i) {
        u[i] = m->r[omr_u_vr[i]];
    }
    arg[0] = m->data.x;
    arg[1] = u;
    arg[2] = p;
    arg[3] = &on;
    res[0] = xdot;
    if (omr_plant_rhs(arg, res, iw, w, 0) != 0) {
        omr_log(m, fmi2Error, "omr_plant_rhs failed at t = %g", m->time);
        return fmi2Error;
    }
    for (i = 0; i < OMR_ME_NX; ++i) {
        if (!isfinite(xdot[i])) {
            omr_log(m, fmi2Error, "the plant's state derivative %d is not finite at t = %g", i, m->time);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

double omr_me_payload_on(const omr_instance *m, double t) {
    return omr_time_cmp(m, m->r[OMR_VR_payload_time], t) <= 0 ? 1.0 : 0.0;
}

int omr_me_next_event(const omr_instance *m, double t, double *when) {
    if (omr_time_cmp(m, m->r[OMR_VR_payload_time], t) > 0) {
        *when = m->r[OMR_VR_payload_time];
        return 1;
    }
    return 0;
}

fmi2Status omr_me_outputs(omr_instance *m, double on) {
    double xdot[OMR_ME_NX] = {0.0}, keep[OMR_ME_NX];
    int i, initializing = (m->state & (OMR_INSTANTIATED | OMR_INITIALIZATION)) != 0;
    fmi2Status status;
    if (initializing) { /* the state the plant will start from: at rest at (x0, y0, theta0) */
        for (i = 0; i < OMR_ME_NX; ++i) {
            keep[i] = m->data.x[i];
            m->data.x[i] = 0.0;
        }
        m->data.x[0] = m->r[OMR_VR_x0];
        m->data.x[1] = m->r[OMR_VR_y0];
        m->data.x[2] = m->r[OMR_VR_theta0];
    }
    status = omr_me_derivatives(m, on, xdot);
    if (initializing) {
        for (i = 0; i < OMR_ME_NX; ++i) {
            m->data.x[i] = keep[i];
        }
    }
    if (status != fmi2OK) {
        return status;
    }
    for (i = 3; i < OMR_ME_NX; ++i) { /* xdot[0 .. 2] are the velocity outputs */
        m->r[omr_me_derivative_vr[i - 3]] = xdot[i];
    }
    return fmi2OK;
}
