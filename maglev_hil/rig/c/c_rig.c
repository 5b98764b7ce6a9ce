/*
 * c_rig: a rig process built on the C state machine a firmware author would flash
 * (firmware_protocol/c/mp_rig.c and maglev_protocol.c), in a small POSIX harness.
 *
 *   c_rig PERIOD_US WATCHDOG_MS BOOT_EPOCH DURATION_MS TO_PLANT_FD FROM_PLANT_FD \
 *         OVERVOLTAGE_MV RT_PRIORITY CPU
 *
 * OVERVOLTAGE_MV: the firmware's limit (65535: none configured), as mp_rig's config takes it.
 * RT_PRIORITY (0: none) and CPU (-1: any): the real-time set-up of maglev_hil/realtime.py,
 * done here because mlockall holds only for the process that calls it: SCHED_FIFO, the CPU,
 * mlockall, a 1 ns timer slack, each step one `rt:` line on stderr worded as the host's
 * (docs/realtime.md); a step refused is said and the run goes on.
 *
 * The harness does what a microcontroller's main loop does, with POSIX standing in for the
 * hardware: a pseudo-terminal is the UART (its path goes to stdout, one line), CLOCK_MONOTONIC
 * with absolute deadlines is the 1 kHz timer, and the plant -- sensor and coils -- is the
 * Python model on the other end of two pipes (maglev_hil/rig/plant_pipe.py). Per tick:
 * mp_rig_tick, a reading from the plant, mp_rig_sensor_frame, the Status pages every 100 ms.
 * Per received byte: what mp_rig_stream_feed does, spelled out with the public calls so the
 * harness sees each CoilCommand (mp_rig_poll, the stream decoder in the rig's session,
 * mp_rig_refused per refusal, mp_rig_handle) and measures its round trip: from the send of
 * the SensorFrame it answers to its arrival, the first command per frame. Whenever the output the
 * firmware drives (mp_rig_output) changes, the plant is told the voltage and the instant it
 * took effect (a watchdog trip at its exact instant).
 *
 * Plant records, 24 bytes, little-endian: kind ('S' sample, 'U' output), state, faults, 0,
 * upper_mv (int32), t_ns (int64), seq (int64). A sample is answered with 16 bytes: the
 * reading in nm (int64) and whether there is one (uint8, 7 bytes of padding).
 *
 * Ends at SIGINT/SIGTERM or after DURATION_MS (0: never); prints one JSON line on stdout.
 * The process's own stalls pause the emulated rig (as in maglev_hil/rig/process.py).
 */
#define _GNU_SOURCE /* ppoll, cfmakeraw, posix_openpt, sched_setaffinity */

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "maglev_protocol.h"
#include "mp_rig.h"

static volatile sig_atomic_t stop_requested = 0;
static void on_signal(int sig) { (void)sig; stop_requested = 1; }

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

static int to_plant = -1, from_plant = -1, pty_master = -1;
static uint64_t frames_sent = 0, unsent = 0, stalls = 0;
static double stall_at_ms[32];
static uint64_t sent_ns[256];
static uint8_t answered[256];
#define RTT_BINS 20000 /* 1 us bins */
static uint32_t rtt_hist[RTT_BINS + 1];
static uint64_t rtt_n = 0, rtt_max = 0;

static void note_command(const mp_coil_command *c, uint64_t at)
{
    uint8_t s = c->answers_seq;
    uint64_t rtt, us;
    if (answered[s] || !sent_ns[s] || at < sent_ns[s]) return;
    answered[s] = 1;
    rtt = at - sent_ns[s];
    us = rtt / 1000u;
    rtt_hist[us < RTT_BINS ? us : RTT_BINS]++;
    if (rtt > rtt_max) rtt_max = rtt;
    ++rtt_n;
}

static double rtt_quantile(double q)
{
    uint64_t rank = (uint64_t)(q * (double)rtt_n + 0.999999), seen = 0;
    size_t i;
    if (rank < 1) rank = 1;
    for (i = 0; i <= RTT_BINS; ++i) {
        seen += rtt_hist[i];
        if (seen >= rank) return i < RTT_BINS ? (double)(i + 1) : (double)rtt_max / 1e3;
    }
    return (double)rtt_max / 1e3;
}

static int feed_byte(mp_rig *r, mp_stream *s, uint8_t byte, uint64_t t, uint64_t now,
                     mp_message *reply)
{
    mp_message m;
    mp_rx_result got;
    mp_rig_poll(r, t); /* a trip ends the session before the frame is checked */
    s->session = r->session;
    got = mp_stream_feed(s, byte, t, &m);
    if (got == MP_RX_REFUSED) {
        mp_rig_refused(r, t);
        return 0;
    }
    if (got != MP_RX_MESSAGE) return 0;
    if (m.kind == MP_COIL_COMMAND) note_command(&m.u.coil_command, now);
    return mp_rig_handle(r, &m, 1, t, reply);
}
/* One `rt:` line per step, worded as realtime.Step.line (Python's OSError text). */
static void rt_step(const char *name, int ok, const char *detail)
{
    fprintf(stderr, "rt: %s: %s (%s)\n", name, ok ? "done" : "not permitted", detail);
}

static void rt_refused(const char *name, int err)
{
    char detail[128];
    snprintf(detail, sizeof detail, "[Errno %d] %s", err, strerror(err));
    rt_step(name, 0, detail);
}

static void realtime_setup(int priority, int cpu)
{
    struct sched_param sp;
    char detail[64];
    int slack;
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = priority;
    if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0) {
        snprintf(detail, sizeof detail, "priority %d", priority);
        rt_step("SCHED_FIFO", 1, detail);
    } else {
        rt_refused("SCHED_FIFO", errno);
    }
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) == 0) {
            snprintf(detail, sizeof detail, "CPU %d", cpu);
            rt_step("affinity", 1, detail);
        } else {
            rt_refused("affinity", errno);
        }
    }
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) rt_step("mlockall", 1, "current and future pages");
    else rt_step("mlockall", 0, strerror(errno));
    slack = prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0);
    if (prctl(PR_SET_TIMERSLACK, 1UL, 0, 0, 0) == 0) {
        snprintf(detail, sizeof detail, "1 ns (was %d ns)", slack);
        rt_step("timer slack", 1, detail);
    } else {
        rt_step("timer slack", 0, strerror(errno));
    }
    fflush(stderr);
}

static int16_t out_upper = 0;
static int last_state = -1, last_faults = -1;

static int write_all(int fd, const void *buf, size_t len)
{
    const uint8_t *p = buf;
    while (len) {
        ssize_t n = write(fd, p, len);
        if (n < 0) {
            if (errno == EINTR) continue;
            return -1;
        }
        p += n;
        len -= (size_t)n;
    }
    return 0;
}

static int read_all(int fd, void *buf, size_t len)
{
    uint8_t *p = buf;
    while (len) {
        ssize_t n = read(fd, p, len);
        if (n <= 0) {
            if (n < 0 && errno == EINTR) continue;
            return -1;
        }
        p += n;
        len -= (size_t)n;
    }
    return 0;
}

static void put_le(uint8_t *b, uint64_t v, int n)
{
    int i;
    for (i = 0; i < n; ++i) b[i] = (uint8_t)(v >> (8 * i));
}

static int plant_record(char kind, const mp_rig *r, int32_t upper_mv, uint64_t t_ns, int64_t seq)
{
    uint8_t rec[24];
    rec[0] = (uint8_t)kind;
    rec[1] = r->state;
    rec[2] = r->faults;
    rec[3] = 0;
    put_le(rec + 4, (uint32_t)upper_mv, 4);
    put_le(rec + 8, t_ns, 8);
    put_le(rec + 16, (uint64_t)seq, 8);
    return write_all(to_plant, rec, sizeof rec);
}

/* Tell the plant when the driven output changed: from the watchdog's instant if it tripped. */
static void follow_output(mp_rig *r, uint64_t t_ns, uint64_t *last_t)
{
    int16_t up, lo;
    uint64_t at = t_ns;
    mp_rig_output(r, &up, &lo);
    if (up == out_upper) return;
    if (r->tripped && r->trip_ns > *last_t && r->trip_ns < at) at = r->trip_ns;
    out_upper = up;
    *last_t = at;
    plant_record('U', r, up, at, -1);
}

static int send_message(const mp_message *m);

/* Status page 0 at once when the state or the faults changed (before the next frame), so a
 * host knows the fault code of the first FAULTED frame. */
static void state_changed(mp_rig *r)
{
    mp_message page;
    uint32_t errors[MP_NUM_REASONS] = {0};
    if (r->state == last_state && r->faults == last_faults) return;
    last_state = r->state;
    last_faults = r->faults;
    mp_rig_status_page(r, errors, 0, &page);
    send_message(&page);
}

static int send_message(const mp_message *m)
{
    uint8_t wire[MP_SERIAL_WIRE_LEN];
    ssize_t n;
    if (mp_encode_serial(m, 0, wire) != MP_OK) return 0;
    n = write(pty_master, wire, sizeof wire);
    if (n != (ssize_t)sizeof wire) { /* no host reading: the frame is dropped whole */
        ++unsent;
        return 0;
    }
    return 1;
}

int main(int argc, char **argv)
{
    mp_rig_config cfg;
    mp_rig rig;
    mp_stream rx;
    mp_message msg, reply;
    uint64_t period, duration, t0, due, k = 0, last_u_t = 0, next_status = 0, end;
    char *slave_name;
    int slave;
    struct termios tio;
    struct sigaction sa;
    uint32_t errors[MP_NUM_REASONS];
    char trip[32];
    char overvoltage[16];
    static char hist_list[(RTT_BINS + 1) * 26]; /* "[20000, 4294967295], " per bin, at most */
    char stall_list[32 * 16];

    if (argc != 10) {
        fprintf(stderr, "usage: c_rig PERIOD_US WATCHDOG_MS BOOT_EPOCH DURATION_MS "
                        "TO_PLANT_FD FROM_PLANT_FD OVERVOLTAGE_MV RT_PRIORITY CPU\n");
        return 2;
    }
    period = strtoull(argv[1], NULL, 10) * 1000u;
    memset(&cfg, 0, sizeof cfg);
    cfg.node_id = 1;
    cfg.watchdog_ms = (uint8_t)atoi(argv[2]);
    cfg.boot_epoch = (uint16_t)atoi(argv[3]);
    cfg.overvoltage_mv = (uint16_t)strtoul(argv[7], NULL, 10);
    cfg.fw_major = 0;
    cfg.fw_minor = 1;
    cfg.fw_patch = 0;
    duration = strtoull(argv[4], NULL, 10) * 1000000u;
    to_plant = atoi(argv[5]);
    from_plant = atoi(argv[6]);
    if (period == 0 || cfg.watchdog_ms < MP_WATCHDOG_MIN_MS ||
        (cfg.overvoltage_mv > 0x7FFF && cfg.overvoltage_mv != MP_OVERVOLTAGE_NONE)) {
        fprintf(stderr, "c_rig: bad period, watchdog or overvoltage limit\n");
        return 2;
    }
    if (atoi(argv[8]) > 0) realtime_setup(atoi(argv[8]), atoi(argv[9]));

    /* before the path is printed: whoever reads it may signal the end at once */
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    pty_master = posix_openpt(O_RDWR | O_NOCTTY);
    if (pty_master < 0 || grantpt(pty_master) || unlockpt(pty_master) ||
        (slave_name = ptsname(pty_master)) == NULL) {
        perror("c_rig: pty");
        return 4;
    }
    slave = open(slave_name, O_RDWR | O_NOCTTY); /* kept open: a host's close hangs nothing */
    if (slave < 0 || tcgetattr(slave, &tio)) {
        perror("c_rig: pty slave");
        return 4;
    }
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    printf("%s\n", slave_name);
    fflush(stdout);

    mp_rig_init(&rig, &cfg);
    mp_stream_init(&rx);
    t0 = now_ns();
    due = t0;
    end = duration ? t0 + duration : UINT64_MAX;

    while (!stop_requested) {
        uint64_t now = now_ns();
        if (now >= due) {
            uint64_t t, late = now - due;
            uint8_t rb[16];
            int64_t nm;
            int16_t code;
            int valid;
            if (late >= period) { /* this process stalled: the emulated rig pauses */
                uint64_t shift = late / period * period;
                t0 += shift;
                due += shift;
                if (end != UINT64_MAX) end += shift;
                if (stalls < 32) stall_at_ms[stalls] = (double)(due - t0) / 1e6;
                ++stalls;
            }
            if (due >= end) break;
            t = due - t0;
            mp_rig_tick(&rig, t);
            follow_output(&rig, t, &last_u_t);
            state_changed(&rig);
            if (plant_record('S', &rig, out_upper, t, (int64_t)k) || read_all(from_plant, rb, 16))
                break; /* the plant is gone */
            nm = 0;
            {
                int i;
                for (i = 7; i >= 0; --i) nm = (nm << 8) | rb[i];
            }
            valid = mp_position_encode((int32_t)(nm > INT32_MAX ? INT32_MAX
                                                 : nm < INT32_MIN ? INT32_MIN : nm),
                                       rb[8], &code);
            if (t >= next_status) {
                uint8_t page;
                memcpy(errors, rx.errors, sizeof errors);
                for (page = 0; page < 6; ++page) {
                    mp_rig_status_page(&rig, errors, page, &msg);
                    send_message(&msg);
                }
                next_status = t + 100000000u;
            }
            mp_rig_sensor_frame(&rig, t, code, valid, 0, 0, &msg);
            {
                uint8_t seq = msg.u.sensor_frame.seq;
                sent_ns[seq] = 0;
                answered[seq] = 0;
                if (send_message(&msg)) sent_ns[seq] = now_ns();
            }
            ++frames_sent;
            ++k;
            due = t0 + k * period;
            continue;
        }
        {
            struct pollfd pfd;
            struct timespec ts;
            uint64_t wait = due - now;
            pfd.fd = pty_master;
            pfd.events = POLLIN;
            ts.tv_sec = (time_t)(wait / 1000000000u);
            ts.tv_nsec = (long)(wait % 1000000000u);
            if (ppoll(&pfd, 1, &ts, NULL) > 0 && (pfd.revents & POLLIN) && now_ns() < due) {
                uint8_t buf[512];
                ssize_t n = read(pty_master, buf, sizeof buf), i;
                uint64_t arrived = now_ns(), t = arrived - t0;
                for (i = 0; i < n; ++i) {
                    if (feed_byte(&rig, &rx, buf[i], t, arrived, &reply)) send_message(&reply);
                }
                follow_output(&rig, t, &last_u_t);
                state_changed(&rig);
            }
        }
    }

    {
        size_t i, n = stalls < 32 ? (size_t)stalls : 32, used = 0;
        stall_list[0] = '\0';
        for (i = 0; i < n && used + 24 < sizeof stall_list; ++i) {
            used += (size_t)snprintf(stall_list + used, sizeof stall_list - used, "%s%.3f",
                                     i ? ", " : "", stall_at_ms[i]);
        }
    }
    { /* the non-empty 1 us bins, [us, count] each, so that runs can be pooled */
        size_t i, used = 0;
        hist_list[0] = '\0';
        for (i = 0; i <= RTT_BINS; ++i) {
            if (!rtt_hist[i] || used + 32 > sizeof hist_list) continue;
            used += (size_t)snprintf(hist_list + used, sizeof hist_list - used, "%s[%lu, %lu]",
                                     used ? ", " : "", (unsigned long)i,
                                     (unsigned long)rtt_hist[i]);
        }
    }
    if (cfg.overvoltage_mv == MP_OVERVOLTAGE_NONE) strcpy(overvoltage, "null");
    else snprintf(overvoltage, sizeof overvoltage, "%u", (unsigned)cfg.overvoltage_mv);
    if (rig.tripped) {
        snprintf(trip, sizeof trip, "%.9f", (double)rig.trip_ns / 1e9);
    } else {
        strcpy(trip, "null");
    }
    printf("{\"rig\": {\"firmware\": \"c\", \"state\": \"%s\", \"faults\": %u, "
           "\"watchdog_ms\": %u, \"overvoltage_mv\": %s, \"watchdog_trips\": %lu, \"watchdog_trip_s\": %s, "
           "\"missed_commands\": %lu, \"stale_commands\": %lu, \"frames\": %lu}, "
           "\"link\": {\"frames_sent\": %lu, \"unsent\": %lu, \"messages_in\": %lu, "
           "\"rtt_us\": {\"p50\": %.1f, \"p99\": %.1f, \"max\": %.1f, \"n\": %lu, "
           "\"hist\": [%s]}, "
           "\"bad_frames\": {\"bad_crc\": %lu, \"bad_length\": %lu, \"unknown_type\": %lu, "
           "\"bad_field\": %lu, \"counter_repeat\": %lu, \"counter_jump\": %lu}}, "
           "\"loop\": {\"cycles\": %lu, \"stalls\": %lu, \"stall_at_ms\": [%s]}}\n",
           rig.state == MP_STATE_IDLE ? "idle" : rig.state == MP_STATE_ARMED ? "armed" : "faulted",
           (unsigned)rig.faults, (unsigned)rig.watchdog_ms, overvoltage,
           (unsigned long)rig.watchdog_trips,
           trip,
           (unsigned long)rig.missed_commands, (unsigned long)rig.stale_commands,
           (unsigned long)frames_sent, (unsigned long)frames_sent, (unsigned long)unsent,
           (unsigned long)rx.received, rtt_quantile(0.5), rtt_quantile(0.99),
           (double)rtt_max / 1e3, (unsigned long)rtt_n, hist_list, (unsigned long)rx.errors[1], (unsigned long)rx.errors[2],
           (unsigned long)rx.errors[3], (unsigned long)rx.errors[4], (unsigned long)rx.errors[5],
           (unsigned long)rx.errors[6], (unsigned long)k, (unsigned long)stalls, stall_list);
    fflush(stdout);
    close(slave);
    close(pty_master);
    return 0;
}
