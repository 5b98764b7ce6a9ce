/*
 * The POSIX HAL: the firmware of fw_rig.c with the simulated rig, as a host process. A
 * pseudo-terminal is the UART (its path printed on stdout, one line; the slave kept open,
 * so a host's close hangs nothing), CLOCK_MONOTONIC the timer, poll the idle. For running
 * and testing the portable part on a workstation with the host's own serial transport,
 * no QEMU and no board (tests/test_firmware.py).
 *
 *   fw_posix PERIOD_US WATCHDOG_MS BOOT_EPOCH SEED     ends at SIGINT/SIGTERM (exit 0)
 */
#define _GNU_SOURCE /* posix_openpt, cfmakeraw, ppoll */

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "fw_hal.h"
#include "fw_rig.h"
#include "sim_rig.h"

static int master = -1;
static uint64_t t0_us;
static uint8_t rx_buf[512];
static size_t rx_n, rx_i;
static volatile sig_atomic_t stop;

static void on_signal(int sig)
{
    (void)sig;
    stop = 1;
}

static uint64_t mono_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

uint64_t fw_hal_time_us(void) { return mono_us() - t0_us; }
uint32_t fw_hal_irq_save(void) { return 0; } /* one thread, no interrupts */
void fw_hal_irq_restore(uint32_t saved) { (void)saved; }

int fw_hal_rx(uint8_t *byte)
{
    if (rx_i >= rx_n) {
        ssize_t n = read(master, rx_buf, sizeof rx_buf);
        if (n <= 0) {
            return 0;
        }
        rx_n = (size_t)n;
        rx_i = 0;
    }
    *byte = rx_buf[rx_i++];
    return 1;
}

int fw_hal_tx(const uint8_t *data, size_t n)
{
    return write(master, data, n) == (ssize_t)n; /* no host reading: dropped whole */
}

static uint64_t next_tick_us;

void fw_hal_idle(void)
{
    struct pollfd p = {0};
    struct timespec ts = {0, 0};
    uint64_t now = fw_hal_time_us(), wait = now >= next_tick_us ? 0 : next_tick_us - now;
    p.fd = master;
    p.events = POLLIN;
    ts.tv_sec = (time_t)(wait / 1000000u);
    ts.tv_nsec = (long)(wait % 1000000u) * 1000L;
    (void)ppoll(&p, 1, &ts, NULL);
}

int main(int argc, char **argv)
{
    static fw_rig fw;
    mp_rig_config cfg = {0};
    struct termios tio;
    struct sigaction sa = {0};
    uint32_t period_us;
    char *name;
    int slave;
    if (argc != 5 || (period_us = (uint32_t)strtoul(argv[1], NULL, 10)) == 0) {
        fprintf(stderr, "usage: fw_posix PERIOD_US WATCHDOG_MS BOOT_EPOCH SEED\n");
        return 2;
    }
    cfg.node_id = 1;
    cfg.watchdog_ms = (uint8_t)atoi(argv[2]);
    cfg.boot_epoch = (uint16_t)atoi(argv[3]);
    cfg.overvoltage_mv = MP_OVERVOLTAGE_NONE;
    cfg.fw_minor = 1;
    sim_rig_seed((uint32_t)strtoul(argv[4], NULL, 10) + 1u);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) || unlockpt(master) || !(name = ptsname(master)) ||
        (slave = open(name, O_RDWR | O_NOCTTY)) < 0 || tcgetattr(slave, &tio)) {
        perror("fw_posix: pty");
        return 4;
    }
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    printf("%s\n", name);
    fflush(stdout);
    t0_us = mono_us();
    fw_rig_init(&fw, &cfg, period_us);
    while (!stop) {
        uint64_t now = fw_hal_time_us();
        fw_rig_poll(&fw);
        if (now >= next_tick_us) { /* absolute deadlines; a stall skips the missed ones */
            next_tick_us += period_us * ((now - next_tick_us) / period_us + 1u);
            fw_rig_tick(&fw);
        }
        fw_hal_idle();
    }
    close(slave);
    close(master);
    return 0;
}
