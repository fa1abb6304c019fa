/*
 * Board hooks for QEMU's netduinoplus2 (an STM32F405, Cortex-M4F; SYSCLK 168 MHz in the
 * board model), the emulated board `make arm-qemu` runs main_systick.c on. They replace
 * main_systick.c's weak defaults:
 *
 * - omr_board_read_pose reads the next sample of a recorded trajectory, the CSV file the
 *   example program takes (t,x,y,theta,x_d,y_d,theta_d; '#' lines and blank lines skipped),
 *   named by the second word of the semihosting command line (QEMU's
 *   -semihosting-config arg=...); omr_board_reference hands on that sample's reference;
 * - omr_board_write_voltages prints the sample as the example program does (t, u1 ..
 *   u<OMR_POFC_NU>, then status), and the emulated time at which the sample began (the
 *   first hook after the tick), in microseconds since the first sample, from TIM2;
 * - the end of the file ends the run (exit status 0), an unreadable line or file ends it
 *   with status 2.
 *
 * Output goes over semihosting (newlib's rdimon: link with -specs=rdimon.specs). The
 * first line, "# boot ...", says where the core took its reset vector and stack from
 * (VTOR and the table it points at) and whether the reset handler initialised .data.
 * Only for this emulated board: TIM2's model in QEMU counts at 1 GHz of emulated time
 * (the real part's TIM2 runs from APB1, 84 MHz at full speed).
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "omr_pofc.h"

void omr_board_read_pose(omr_real q[3]);
void omr_board_reference(uint32_t k, omr_real q_d[3]);
void omr_board_write_voltages(const omr_real u[OMR_POFC_NU], int status);
extern void initialise_monitor_handles(void);

#define OMR_TIM2_HZ 1000000000UL /* QEMU's STM32F2xx timer model */
#define OMR_TIM2(offset) (*(volatile uint32_t *)(0x40000000u + (offset)))
#define OMR_SCB_VTOR (*(volatile uint32_t *)0xE000ED08u)
#define OMR_SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define OMR_LINE_MAX 510

/* In .data: reads back as this value only if the reset handler copied .data from flash. */
static volatile uint32_t omr_data_check = 0x0DA7A0C5u;

static FILE *omr_input;
static unsigned long omr_lineno;
static uint32_t omr_first_us, omr_sample_us;
static int omr_started;
static double omr_t;
static omr_real omr_q_d[3];

/* A semihosting call (ARM's "Semihosting for AArch32 and AArch64": bkpt 0xAB in Thumb). */
static int omr_semihost(int op, void *arg) {
    register int r0 __asm("r0") = op;
    register void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

/* The second word of the semihosting command line (SYS_GET_CMDLINE), or NULL. */
static const char *omr_input_name(void) {
    static char line[256];
    struct {
        char *buffer;
        int length;
    } block = {line, (int)sizeof line - 1};
    char *space;
    if (omr_semihost(0x15, &block) != 0 || block.length <= 0) {
        return NULL;
    }
    line[block.length] = '\0';
    space = strchr(line, ' ');
    return space && space[1] ? space + 1 : NULL;
}

static uint32_t omr_elapsed_us(void) {
    return OMR_TIM2(0x24); /* CNT */
}

/* TIM2 free-running at 1 MHz: prescaler, auto-reload at the top, update, enable. */
static void omr_start_timer(void) {
    OMR_TIM2(0x28) = (uint32_t)(OMR_TIM2_HZ / 1000000UL) - 1u; /* PSC */
    OMR_TIM2(0x2C) = 0xFFFFFFFFu;                              /* ARR */
    OMR_TIM2(0x14) = 1u;                                       /* EGR: UG loads PSC */
    OMR_TIM2(0x00) = 1u;                                       /* CR1: CEN */
}

static void omr_fail(const char *what) {
    printf("# error: %s (line %lu)\n", what, omr_lineno);
    exit(2);
}

static void omr_start(void) {
    const char *name;
    initialise_monitor_handles();
    printf("# boot vtor=0x%08lx sp0=0x%08lx reset=0x%08lx data=0x%08lx systick_reload=%lu core_hz=%lu\n",
           (unsigned long)OMR_SCB_VTOR, (unsigned long)((volatile const uint32_t *)OMR_SCB_VTOR)[0],
           (unsigned long)((volatile const uint32_t *)OMR_SCB_VTOR)[1], (unsigned long)omr_data_check,
           (unsigned long)OMR_SYST_RVR + 1ul, (unsigned long)OMR_CORE_HZ);
    name = omr_input_name();
    if (!name) {
        omr_fail("no input file on the semihosting command line");
    }
    omr_input = fopen(name, "r");
    if (!omr_input) {
        omr_fail("cannot open the input file");
    }
    printf("t");
    {
        int motor;
        for (motor = 1; motor <= OMR_POFC_NU; ++motor) {
            printf(",u%d", motor);
        }
    }
    printf(",status,t_board_us\n");
    omr_started = 1;
}

void omr_board_read_pose(omr_real q[3]) {
    static int header;
    char line[OMR_LINE_MAX + 2];
    if (!omr_started) {
        omr_start_timer();
        omr_first_us = omr_elapsed_us();
    }
    omr_sample_us = omr_elapsed_us();
    if (!omr_started) {
        omr_start();
    }
    for (;;) {
        double v[7];
        char *p = line, *end;
        int i;
        if (!fgets(line, sizeof line, omr_input)) {
            printf("# end: %lu lines\n", omr_lineno);
            fclose(omr_input);
            exit(0);
        }
        ++omr_lineno;
        if (line[0] == '#' || line[strspn(line, " \t\r\n")] == '\0') {
            continue;
        }
        if (!header && strncmp(line, "t,x,y,theta,x_d,y_d,theta_d", 27) == 0) {
            header = 1;
            continue;
        }
        for (i = 0; i < 7; ++i) {
            v[i] = strtod(p, &end);
            if (end == p || (i < 6 ? *end != ',' : end[strspn(end, " \t\r\n")] != '\0')) {
                omr_fail("expected 7 numbers separated by commas");
            }
            p = end + 1;
        }
        omr_t = v[0];
        for (i = 0; i < 3; ++i) {
            q[i] = (omr_real)v[1 + i];
            omr_q_d[i] = (omr_real)v[4 + i];
        }
        return;
    }
}

void omr_board_reference(uint32_t k, omr_real q_d[3]) {
    int i;
    (void)k;
    for (i = 0; i < 3; ++i) {
        q_d[i] = omr_q_d[i];
    }
}

void omr_board_write_voltages(const omr_real u[OMR_POFC_NU], int status) {
    int i;
    printf("%.3f", omr_t);
    for (i = 0; i < OMR_POFC_NU; ++i) {
        printf(",%.9g", (double)u[i]);
    }
    printf(",%d,%lu\n", status, (unsigned long)(omr_sample_us - omr_first_us));
}
