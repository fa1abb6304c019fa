/*
 * omr_codegen's plant model for the FMI runtime: fixed-step RK4 of the generated
 * kernel, substeps of at most h_max, the payload switched on at payload_time
 * exactly (the communication step is split there). Copied unchanged into sources/.
 */
#include <math.h>

#include "omr_fmu.h"
#include "omr_plant_kernel.h"

/* Two warnings are silenced, for the CasADi kernel only: its calling convention passes
 * work arrays and a memory index to every kernel, used or not (-Wunused-parameter), and
 * its selects test a double that is exactly 0.0 or 1.0, as in (a?b:0) (clang's
 * -Wfloat-conversion). */
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif
#if defined(__clang__)
#pragma clang diagnostic ignored "-Wfloat-conversion"
#endif
#include "omr_plant_kernel.c"
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

void omr_model_reset(omr_instance *m) {
    int i;
    for (i = 0; i < 6; ++i) {
        m->data.x[i] = 0.0;
    }
}

fmi2Status omr_model_start(omr_instance *m) {
    m->data.x[0] = m->r[OMR_VR_x0];
    m->data.x[1] = m->r[OMR_VR_y0];
    m->data.x[2] = m->r[OMR_VR_theta0];
    m->data.x[3] = 0.0;
    m->data.x[4] = 0.0;
    m->data.x[5] = 0.0;
    return fmi2OK;
}

void omr_model_outputs(omr_instance *m) {
    const double *x = m->data.x;
    if (m->state & (OMR_INSTANTIATED | OMR_INITIALIZATION)) {
        m->r[OMR_VR_x] = m->r[OMR_VR_x0];
        m->r[OMR_VR_y] = m->r[OMR_VR_y0];
        m->r[OMR_VR_theta] = m->r[OMR_VR_theta0];
        m->r[OMR_VR_vx] = 0.0;
        m->r[OMR_VR_vy] = 0.0;
        m->r[OMR_VR_omega] = 0.0;
        return;
    }
    m->r[OMR_VR_x] = x[0];
    m->r[OMR_VR_y] = x[1];
    m->r[OMR_VR_theta] = x[2];
    m->r[OMR_VR_vx] = x[3];
    m->r[OMR_VR_vy] = x[4];
    m->r[OMR_VR_omega] = x[5];
}

/* Integrate over [t0, t1] with the payload flag fixed. */
static int omr_plant_integrate(omr_instance *m, const double p[OMR_PLANT_NP], double t0, double t1, double on) {
    const casadi_real *arg[omr_plant_kernel_SZ_ARG];
    casadi_real *res[omr_plant_kernel_SZ_RES];
    casadi_int iw[omr_plant_kernel_SZ_IW + 1];
    casadi_real w[omr_plant_kernel_SZ_W + 1];
    double u[3], next[6], h;
    long n, k;
    int i;

    if (!(t1 > t0)) {
        return 0;
    }
    n = (long)ceil((t1 - t0) / m->r[OMR_VR_h_max] - 1e-9);
    if (n < 1) {
        n = 1;
    }
    h = (t1 - t0) / (double)n;
    u[0] = m->r[OMR_VR_u1];
    u[1] = m->r[OMR_VR_u2];
    u[2] = m->r[OMR_VR_u3];
    arg[0] = m->data.x;
    arg[1] = u;
    arg[2] = p;
    arg[3] = &on;
    arg[4] = &h;
    res[0] = next;
    for (k = 0; k < n; ++k) {
        if (omr_plant_kernel(arg, res, iw, w, 0) != 0) {
            return 1;
        }
        for (i = 0; i < 6; ++i) {
            if (!isfinite(next[i])) {
                return 1;
            }
            m->data.x[i] = next[i];
        }
    }
    return 0;
}

fmi2Status omr_model_do_step(omr_instance *m, double t, double h) {
    double p[OMR_PLANT_NP];
    double tp = m->r[OMR_VR_payload_time], t1 = t + h;
    int i, failed;

    for (i = 0; i < OMR_PLANT_NP; ++i) {
        p[i] = m->r[omr_plant_param_vr[i]];
    }
    if (tp <= t) {
        failed = omr_plant_integrate(m, p, t, t1, 1.0);
    } else if (tp >= t1) {
        failed = omr_plant_integrate(m, p, t, t1, 0.0);
    } else {
        failed = omr_plant_integrate(m, p, t, tp, 0.0) || omr_plant_integrate(m, p, tp, t1, 1.0);
    }
    if (failed) {
        omr_log(m, fmi2Error, "the plant state became non-finite in [%g, %g]", t, t1);
        return fmi2Error;
    }
    return fmi2OK;
}
