/* A policy as generated C, on a Cortex-M4F under QEMU (mps2-an386), printing over semihosting
 * (newlib's rdimon).
 *
 * Prints the policy's action bits at fixed observations (the first POLICY_OBS_SIZE values of
 * each row of `probes`; for CartPole the same observations as the Rust firmware), then, for a
 * CartPole policy, runs it in closed loop with a cart-pole plant. The host test
 * (tests/tests/firmware.rs) compares the printed bits with the host runtime's f32 actions. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "policy.h"

void initialise_monitor_handles(void);
int main(void);

static uint32_t bits(float x) {
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b;
}

/* The continuous cart-pole: force 30*a, explicit Euler at dt = 0.02, in float. */
static void plant_step(float s[4], float a) {
    const float g = 9.8f, m_cart = 1.0f, m_pole = 0.1f, l = 0.5f, tau = 0.02f;
    const float total = m_pole + m_cart;
    const float pml = m_pole * l;
    const float force = 30.0f * a;
    const float sn = sinf(s[2]), cs = cosf(s[2]);
    const float temp = (force + pml * s[3] * s[3] * sn) / total;
    const float theta_acc = (g * sn - cs * temp) / (l * (4.0f / 3.0f - m_pole * cs * cs / total));
    const float x_acc = temp - pml * theta_acc * cs / total;
    s[0] = s[0] + tau * s[1];
    s[1] = s[1] + tau * x_acc;
    s[2] = s[2] + tau * s[3];
    s[3] = s[3] + tau * theta_acc;
}

static int failed(const float s[4]) {
    const float limit = 12.0f * 2.0f * 3.14159265358979f / 360.0f;
    return fabsf(s[0]) > 2.4f || fabsf(s[2]) > limit;
}

/* Up to 8 observation values per probe; tests/tests/firmware.rs holds the same table. */
static const float probes[8][8] = {
    {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f},
    {0.01f, -0.02f, 0.03f, -0.04f, 0.05f, -0.06f, 1.0f, 0.0f},
    {-0.5f, 0.3f, -0.1f, 0.2f, 0.4f, -0.3f, 0.0f, 1.0f},
    {1.2f, -0.7f, 0.15f, -0.9f, -1.1f, 0.8f, 1.0f, 1.0f},
    {0.0f, 0.0f, 1e-7f, -1e-7f, 1e-7f, -1e-7f, 0.0f, 0.0f},
    {2.0f, 1.0f, -0.2f, 0.19f, 0.6f, -0.45f, 0.0f, 0.0f},
    {-0.003f, 0.004f, -0.05f, 0.05f, -0.25f, 0.125f, 1.0f, 0.0f},
    {0.25f, -0.25f, 0.0625f, -0.0625f, 1.5f, -1.5f, 0.0f, 1.0f},
};

int main(void) {
    float act[POLICY_ACT_SIZE];
    float state[4] = {0.02f, -0.03f, 0.04f, -0.01f};
    int i, steps = 0;
    initialise_monitor_handles();
    printf("policy ram %d bytes\n", POLICY_RAM_BYTES);
    for (i = 0; i < 8; i++) {
        int j;
        policy_act(probes[i], act);
        printf("probe %d c", i);
        for (j = 0; j < POLICY_ACT_SIZE; j++) {
            printf(" %08lx", (unsigned long)bits(act[j]));
        }
        printf("\n");
    }
#if POLICY_OBS_SIZE == 4 && POLICY_ACT_SIZE == 1
    while (steps < 1000) {
        policy_act(state, act);
        plant_step(state, act[0]);
        steps++;
        if (failed(state)) {
            break;
        }
    }
    printf("episode steps %d\n", steps);
#else
    (void)state;
    (void)steps;
    (void)plant_step;
    (void)failed;
    printf("episode none: the plant is a cart-pole\n");
#endif
    return 0;
}
