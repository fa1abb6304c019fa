/*
 * Bare-metal example: POFC at a fixed rate from the SysTick timer, no vendor HAL.
 *
 * SysTick interrupts every OMR_POFC_TS seconds of a core clocked at OMR_CORE_HZ
 * (default 168 MHz; build with -DOMR_CORE_HZ=... for your part); the main loop sleeps
 * until the tick, then runs one controller sample. Replace the three board hooks
 * (weak, so your own definitions win): omr_board_read_pose (the measured pose),
 * omr_board_reference (the reference at sample k) and omr_board_write_voltages
 * (the motor drivers). The defaults hold the robot at the origin.
 *
 * The loop waits for the tick with WFI (the core sleeps until an interrupt). Built with
 * OMR_WAIT_POLL it spins on the tick count instead: the QEMU build (`make arm-qemu`,
 * arm/board_qemu.c) does, since QEMU 7.2 with -icount ...,sleep=off (deterministic
 * emulated time) wakes a WFI only on every second SysTick.
 */
#include <stdint.h>

#include "omr_pofc.h"

#ifndef OMR_CORE_HZ
#define OMR_CORE_HZ 168000000UL
#endif

#define OMR_SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define OMR_SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define OMR_SYST_CVR (*(volatile uint32_t *)0xE000E018u)
/* Core clocks per sample; SysTick's reload is 24 bits, so this must be at most 2^24
 * (at 168 MHz up to about 99 ms; use the external clock source beyond). */
#define OMR_SYST_TICKS ((uint32_t)((double)OMR_CORE_HZ * OMR_POFC_TS + 0.5))

#if defined(OMR_WAIT_POLL)
#define OMR_WAIT_FOR_TICK() ((void)0)
#else
#define OMR_WAIT_FOR_TICK() __asm volatile("wfi")
#endif

static volatile uint32_t ticks;

void SysTick_Handler(void);
void omr_board_read_pose(omr_real q[3]);
void omr_board_reference(uint32_t k, omr_real q_d[3]);
void omr_board_write_voltages(const omr_real u[OMR_POFC_NU], int status);
int main(void);

void SysTick_Handler(void) {
    ticks = ticks + 1u;
}

__attribute__((weak)) void omr_board_read_pose(omr_real q[3]) {
    q[0] = 0;
    q[1] = 0;
    q[2] = 0;
}

__attribute__((weak)) void omr_board_reference(uint32_t k, omr_real q_d[3]) {
    (void)k;
    q_d[0] = 0;
    q_d[1] = 0;
    q_d[2] = 0;
}

__attribute__((weak)) void omr_board_write_voltages(const omr_real u[OMR_POFC_NU], int status) {
    (void)u;
    (void)status;
}

int main(void) {
    static omr_pofc ctrl; /* the controller state: static, no heap */
    uint32_t k = 0, seen = 0;

    omr_pofc_init(&ctrl);
    OMR_SYST_RVR = OMR_SYST_TICKS - 1u;
    OMR_SYST_CVR = 0u;
    OMR_SYST_CSR = 7u; /* processor clock, interrupt on, counter on */
    for (;;) {
        omr_real q[3], q_d[3], u[OMR_POFC_NU]; /* one voltage per motor */
        int status;
        while (ticks == seen) {
            OMR_WAIT_FOR_TICK();
        }
        seen = ticks;
        omr_board_read_pose(q);
        omr_board_reference(k++, q_d);
        status = omr_pofc_step(&ctrl, q, q_d, u); /* on an error u = 0 */
        omr_board_write_voltages(u, status);
    }
}
