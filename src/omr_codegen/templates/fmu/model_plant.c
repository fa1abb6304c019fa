/*
 * omr_codegen's plant model for the FMI runtime: fixed-step RK4 of the generated
 * kernel, substeps of at most h_max (at most OMR_MAX_STEPS_PER_CALL in one step), the
 * payload switched on at payload_time exactly (the communication step is split there).
 * Copied unchanged into sources/.
 */
#include <math.h>

#include "omr_fmu.h"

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
#include "omr_plant_constants.h" /* static: these four define no symbol of their own */
#include "omr_plant_inputs.h"
#include "omr_plant_kernel.h"
#include "omr_plant_kernel_eq1.h"
#include "omr_plant_kernel_small.h"
#include "omr_plant_kernel_eq1_small.h"
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

#if omr_plant_constants_LEN_c != OMR_PLANT_NC || omr_plant_inputs_LEN_d != OMR_PLANT_ND
#error "config.h's OMR_PLANT_NC / OMR_PLANT_ND differ from the plant kernels'"
#endif

void omr_model_reset(omr_instance *m) {
    int i;
    for (i = 0; i < OMR_PLANT_NX; ++i) {
        m->data.x[i] = 0.0;
    }
    m->data.c_valid = 0;
}

/* The singular values of the n x c matrix a (c <= 3 of its columns), largest first:
 * one-sided Jacobi rotations, which resolve small ones to the rounding of the entries. */
static void omr_singular_values(double a[][3], int n, int c, double sv[3]) {
    int sweep, i, j, k;
    for (sweep = 0; sweep < 64; ++sweep) {
        int rotated = 0;
        for (i = 0; i < c - 1; ++i) {
            for (j = i + 1; j < c; ++j) {
                double alpha = 0.0, beta = 0.0, gamma = 0.0, zeta, t, cs, sn;
                for (k = 0; k < n; ++k) {
                    alpha += a[k][i] * a[k][i];
                    beta += a[k][j] * a[k][j];
                    gamma += a[k][i] * a[k][j];
                }
                if (alpha == 0.0 || beta == 0.0 || fabs(gamma) <= 1e-15 * sqrt(alpha * beta)) {
                    continue;
                }
                rotated = 1;
                zeta = (beta - alpha) / (2.0 * gamma);
                t = (zeta >= 0.0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                cs = 1.0 / sqrt(1.0 + t * t);
                sn = cs * t;
                for (k = 0; k < n; ++k) {
                    double x = a[k][i], y = a[k][j];
                    a[k][i] = cs * x - sn * y;
                    a[k][j] = sn * x + cs * y;
                }
            }
        }
        if (!rotated) {
            break;
        }
    }
    for (i = 0; i < c; ++i) {
        double sum = 0.0;
        for (k = 0; k < n; ++k) {
            sum += a[k][i] * a[k][i];
        }
        sv[i] = sqrt(sum);
    }
    for (i = 0; i < c; ++i) { /* sort, largest first */
        for (j = i + 1; j < c; ++j) {
            if (sv[j] > sv[i]) {
                double keep = sv[i];
                sv[i] = sv[j];
                sv[j] = keep;
            }
        }
    }
}

/* How many of the c singular values of a exceed rtol times the largest (rtol < 0: an
 * absolute bound of -rtol). a is overwritten. */
static int omr_rank(double a[][3], int n, int c, double rtol) {
    double sv[3] = {0.0, 0.0, 0.0};
    int i, rank = 0;
    omr_singular_values(a, n, c, sv);
    for (i = 0; i < c; ++i) {
        rank += sv[i] > (rtol < 0.0 ? -rtol : rtol * sv[0]);
    }
    return rank;
}

/* The wheel geometry parameters must give a drivable robot, as the robot file's layout
 * must (spec.check_layout, the same test): the body-frame wheel Jacobian
 * J_i = t_i^T [I, (-y_i, x_i)], each row scaled to unit length and the moment arm to the
 * largest contact distance, of rank 3 (singular values above 1e-9 of the largest).
 * Logs which motion is undriven and returns fmi2Error otherwise. */
static fmi2Status omr_plant_check_layout(omr_instance *m) {
    double J[OMR_NU][3], A[OMR_NU][3], reach = 0.0, arm = 0.0;
    const char *why;
    int i, j, rank;
    for (i = 0; i < OMR_NU; ++i) {
        reach = fmax(reach, hypot(m->r[omr_wheel_vr[i][0]], m->r[omr_wheel_vr[i][1]]));
    }
    reach = reach > 0.0 ? reach : 1.0;
    for (i = 0; i < OMR_NU; ++i) {
        double x = m->r[omr_wheel_vr[i][0]], y = m->r[omr_wheel_vr[i][1]];
        double heading = m->r[omr_wheel_vr[i][2]], roller = tan(m->r[omr_wheel_vr[i][3]]);
        double tx = cos(heading) - roller * sin(heading), ty = sin(heading) + roller * cos(heading);
        double norm;
        J[i][0] = tx;
        J[i][1] = ty;
        J[i][2] = (tx * -y + ty * x) / reach;
        norm = sqrt(J[i][0] * J[i][0] + J[i][1] * J[i][1] + J[i][2] * J[i][2]);
        for (j = 0; j < 3; ++j) {
            J[i][j] /= norm;
            A[i][j] = J[i][j];
        }
        arm = fmax(arm, fabs(J[i][2]));
    }
    rank = omr_rank(A, OMR_NU, 3, 1e-9);
    if (rank == 3) {
        return fmi2OK;
    }
    for (i = 0; i < OMR_NU; ++i) {
        for (j = 0; j < 3; ++j) {
            A[i][j] = J[i][j];
        }
    }
    if (omr_rank(A, OMR_NU, 2, -1e-9) < 2) {
        why = "every wheel drives along one direction, so the robot cannot move across it";
    } else if (arm <= 1e-9) {
        why = "every wheel's rolling direction passes through the centre, so the robot cannot turn";
    } else {
        why = "the wheels' constraints leave one motion of the body undriven";
    }
    omr_log(m, fmi2Error, "parameters wheel1_x .. wheel%d_roller: the wheel Jacobian has rank %d: expected rank 3 "
            "(%s)", OMR_NU, rank, why);
    return fmi2Error;
}

fmi2Status omr_model_start(omr_instance *m) {
    int i;
    if (omr_plant_check_layout(m) != fmi2OK) {
        return fmi2Error;
    }
    m->data.x[0] = m->r[OMR_VR_x0];
    m->data.x[1] = m->r[OMR_VR_y0];
    m->data.x[2] = m->r[OMR_VR_theta0];
    for (i = 3; i < OMR_PLANT_NX; ++i) {
        m->data.x[i] = 0.0; /* at rest, every shaft angle 0 */
    }
    m->data.c_valid = 0; /* the parameters are fixed from here on */
    return fmi2OK;
}

void omr_model_outputs(omr_instance *m) {
    const double *x = m->data.x;
    int i;
    if (m->state & (OMR_INSTANTIATED | OMR_INITIALIZATION)) {
        m->r[OMR_VR_x] = m->r[OMR_VR_x0];
        m->r[OMR_VR_y] = m->r[OMR_VR_y0];
        m->r[OMR_VR_theta] = m->r[OMR_VR_theta0];
        m->r[OMR_VR_vx] = 0.0;
        m->r[OMR_VR_vy] = 0.0;
        m->r[OMR_VR_omega] = 0.0;
        for (i = 0; i < OMR_NU; ++i) {
            m->r[omr_phi_vr[i]] = 0.0;
        }
        return;
    }
    m->r[OMR_VR_x] = x[0];
    m->r[OMR_VR_y] = x[1];
    m->r[OMR_VR_theta] = x[2];
    m->r[OMR_VR_vx] = x[3];
    m->r[OMR_VR_vy] = x[4];
    m->r[OMR_VR_omega] = x[5];
    for (i = 0; i < OMR_NU; ++i) {
        m->r[omr_phi_vr[i]] = x[6 + i];
    }
}

/* A step as at most two pieces of constant payload flag, each of n RK4 substeps. */
typedef struct omr_plant_plan {
    int pieces;
    double duration[2];
    double on[2];
    double substeps[2]; /* as doubles: a huge step must not overflow the count */
} omr_plant_plan;

/* The number of RK4 substeps of at most h_max for a piece of duration d (at least 1). */
static double omr_plant_substeps(const omr_instance *m, double d) {
    double n = ceil(d / m->r[OMR_VR_h_max] - 1e-9);
    return n < 1.0 ? 1.0 : n;
}

/* Split [t, t + h] at payload_time (when it falls strictly inside). */
static omr_plant_plan omr_plant_split(const omr_instance *m, double t, double h) {
    omr_plant_plan plan;
    double tp = m->r[OMR_VR_payload_time];
    int i;
    if (omr_time_cmp(m, tp, t) <= 0 || omr_time_cmp(m, tp, t + h) >= 0) {
        plan.pieces = 1;
        plan.duration[0] = h;
        plan.on[0] = omr_time_cmp(m, tp, t) <= 0 ? 1.0 : 0.0;
    } else {
        plan.pieces = 2;
        plan.duration[0] = tp - t;
        plan.on[0] = 0.0;
        plan.duration[1] = h - (tp - t);
        plan.on[1] = 1.0;
    }
    for (i = 0; i < plan.pieces; ++i) {
        plan.substeps[i] = omr_plant_substeps(m, plan.duration[i]);
    }
    return plan;
}

fmi2Status omr_model_check_step(omr_instance *m, double t, double h) {
    omr_plant_plan plan = omr_plant_split(m, t, h);
    double total = plan.substeps[0] + (plan.pieces > 1 ? plan.substeps[1] : 0.0);
    if (!(total <= (double)OMR_MAX_STEPS_PER_CALL)) {
        omr_log(m, fmi2Error, "fmi2DoStep: communicationStepSize = %g needs %.3g RK4 substeps of at most h_max = %g s; "
                "at most %ld are taken in one step", h, total, m->r[OMR_VR_h_max], OMR_MAX_STEPS_PER_CALL);
        return fmi2Error;
    }
    return fmi2OK;
}

/* The work arrays of the six plant kernels, sized for the largest. */
#define OMR_MAX(a, b) ((a) > (b) ? (a) : (b))
#define OMR_MAX4(a, b, c, d) OMR_MAX(OMR_MAX(a, b), OMR_MAX(c, d))
#define OMR_PLANT_SZ(kind) OMR_MAX(OMR_MAX4(omr_plant_constants_SZ_##kind, omr_plant_inputs_SZ_##kind, \
                                            omr_plant_kernel_SZ_##kind, omr_plant_kernel_eq1_SZ_##kind), \
                                   OMR_MAX(omr_plant_kernel_small_SZ_##kind, omr_plant_kernel_eq1_small_SZ_##kind))

/* Integrate n substeps of d / n with the payload flag fixed; nonzero if the state
 * became non-finite. The step's parameter-only part (omr_plant_constants) is evaluated
 * when the payload flag or the substep differs from the last evaluation's (the
 * parameters are fixed after initialization: in a run, once or twice), its part of the
 * held voltages (omr_plant_inputs) once here, the rest every substep: omr_plant_kernel,
 * or with the Coulomb friction and the rolling resistance off omr_plant_kernel_eq1 (the
 * same step without its terms that are then exactly zero), each first as its _small
 * form (the stages' headings turned by a series from the step's sine and cosine, sc),
 * and again in full (the C library's sine and cosine in every stage) where that says a
 * stage turned too far for the series. */
static int omr_plant_integrate(omr_instance *m, double d, double on, long n) {
    const double *arg[OMR_PLANT_SZ(ARG)];
    double *res[OMR_PLANT_SZ(RES)];
    int iw[OMR_PLANT_SZ(IW) + 1];
    double w[OMR_PLANT_SZ(W) + 1];
    double held[OMR_PLANT_ND], u[OMR_NU], next[OMR_PLANT_NX] = {0.0}, sc[2], small = 0.0, h = d / (double)n;
    long k;
    int i, eq1;

    if (!m->data.c_valid || m->data.c_on != on || m->data.c_h != h) {
        double p[OMR_PLANT_NP];
        for (i = 0; i < OMR_PLANT_NP; ++i) {
            p[i] = m->r[omr_plant_param_vr[i]];
        }
        m->data.c_valid = 0;
        arg[0] = p;
        arg[1] = &on;
        arg[2] = &h;
        res[0] = m->data.c;
        if (omr_plant_constants(arg, res, iw, w, 0) != 0) {
            return 1;
        }
        m->data.c_on = on;
        m->data.c_h = h;
        m->data.c_valid = 1;
    }
    for (i = 0; i < OMR_NU; ++i) {
        u[i] = m->r[omr_u_vr[i]];
    }
    arg[0] = u;
    arg[1] = m->data.c;
    res[0] = held;
    if (omr_plant_inputs(arg, res, iw, w, 0) != 0) {
        return 1;
    }
    arg[0] = m->data.x;
    arg[1] = held;
    arg[2] = sc;
    eq1 = m->r[OMR_VR_tau_coulomb] == 0.0 && m->r[OMR_VR_c_roll] == 0.0;
    for (k = 0; k < n; ++k) {
        sc[0] = sin(m->data.x[2]); /* with cos of the same angle: one sincos call */
        sc[1] = cos(m->data.x[2]);
        res[0] = next;
        res[1] = &small;
        if ((eq1 ? omr_plant_kernel_eq1_small(arg, res, iw, w, 0) : omr_plant_kernel_small(arg, res, iw, w, 0)) != 0) {
            return 1;
        }
        if (small == 0.0 &&
            (eq1 ? omr_plant_kernel_eq1(arg, res, iw, w, 0) : omr_plant_kernel(arg, res, iw, w, 0)) != 0) {
            return 1;
        }
        for (i = 0; i < OMR_PLANT_NX; ++i) {
            if (!isfinite(next[i])) {
                return 1;
            }
            m->data.x[i] = next[i];
        }
    }
    return 0;
}

fmi2Status omr_model_do_step(omr_instance *m, double t, double h) {
    omr_plant_plan plan = omr_plant_split(m, t, h);
    int i;

    for (i = 0; i < plan.pieces; ++i) {
        if (omr_plant_integrate(m, plan.duration[i], plan.on[i], (long)plan.substeps[i])) {
            omr_log(m, fmi2Error, "the plant state became non-finite in [%g, %g]", t, t + h);
            return fmi2Error;
        }
    }
    return fmi2OK;
}
