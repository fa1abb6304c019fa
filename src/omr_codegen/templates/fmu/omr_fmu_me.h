/*
 * omr_codegen's Model Exchange hooks of the plant (model_plant_me.c), shared by the FMI
 * 2.0 and 3.0 glue: the continuous state is the RK4 plant's (omr_model_data.x), its
 * derivative the right-hand side of the same equations (omr_plant_rhs), the payload
 * flag a discrete state the glue keeps and updates at the time event payload_time.
 * Copied unchanged into the Model Exchange plant's sources/.
 */
#ifndef OMR_FMU_ME_H
#define OMR_FMU_ME_H

#include "omr_fmu.h"

#define omr_me_derivatives OMR_SYMBOL(me_derivatives)
#define omr_me_payload_on OMR_SYMBOL(me_payload_on)
#define omr_me_next_event OMR_SYMBOL(me_next_event)
#define omr_me_outputs OMR_SYMBOL(me_outputs)

/* The number of continuous states: pose, velocity and the motor-shaft angles. */
#define OMR_ME_NX OMR_PLANT_NX

/* xdot at the instance's state, inputs and parameters, payload flag on (0 or 1).
 * Returns fmi2Error (logged) if it is not finite. */
fmi2Status omr_me_derivatives(omr_instance *m, double on, double xdot[OMR_ME_NX]);

/* The payload flag at time t: 1 from payload_time on (omr_time_cmp), else 0. */
double omr_me_payload_on(const omr_instance *m, double t);

/* The next time event strictly after t (payload_time, when later): 1 and *when, or 0. */
int omr_me_next_event(const omr_instance *m, double t, double *when);

/* The derivative variables (ax, ay, alpha, phidot1 ..) from the state, flag on. */
fmi2Status omr_me_outputs(omr_instance *m, double on);

#endif /* OMR_FMU_ME_H */
