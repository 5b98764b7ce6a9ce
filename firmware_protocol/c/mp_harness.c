/*
 * Host-side test harness for maglev_protocol.c (not firmware code: uses stdio/stdlib).
 *
 *   mp_harness < commands.txt        line protocol driven by tests/test_protocol_c.py:
 *     E kind node f1 f2 ...          encode  -> "E <can_id> <payload hex> <serial hex>" | "E ERR r"
 *     R                              reset the CAN receivers (one per node id)
 *     F can_id payload_hex|-         CAN rx  -> "F OK kind node f..." | "F ERR r"
 *     S stream_hex                   serial rx, fresh decoder, byte by byte
 *                                    -> "S M kind f..." per message, then "S END e1 .. e6"
 *   mp_harness fuzz serial.bin can.bin
 *     feeds a raw byte stream and a file of CAN records (id u16 LE, len u8, data) through
 *     the decoders; prints every accepted message ("kind f...") and the counters.
 * Field order per kind is the Python dataclass order.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "maglev_protocol.h"

static mp_can_rx rx[64];

static void reset_rx(void)
{
    unsigned i;
    for (i = 0; i < 64; ++i) {
        mp_can_rx_init(&rx[i], (uint8_t)i);
    }
}

static int fields_of(const mp_message *m, long f[8])
{
    switch (m->kind) {
    case MP_CONTROL:
        f[0] = m->u.control.counter; f[1] = m->u.control.opcode; f[2] = m->u.control.arg;
        return 3;
    case MP_CONTROL_REPLY:
        f[0] = m->u.control_reply.counter; f[1] = m->u.control_reply.opcode;
        f[2] = m->u.control_reply.result; f[3] = m->u.control_reply.state;
        f[4] = m->u.control_reply.faults; f[5] = m->u.control_reply.value;
        return 6;
    case MP_COIL_COMMAND:
        f[0] = m->u.coil_command.counter; f[1] = m->u.coil_command.answers_seq;
        f[2] = m->u.coil_command.upper_mv; f[3] = m->u.coil_command.lower_mv;
        f[4] = m->u.coil_command.enable;
        return 5;
    case MP_SENSOR_FRAME:
        f[0] = m->u.sensor_frame.seq; f[1] = m->u.sensor_frame.timestamp_us;
        f[2] = m->u.sensor_frame.upper_um; f[3] = m->u.sensor_frame.lower_um;
        f[4] = m->u.sensor_frame.status;
        return 5;
    case MP_STATUS_SUMMARY:
        f[0] = m->u.status_summary.counter; f[1] = m->u.status_summary.state;
        f[2] = m->u.status_summary.faults; f[3] = m->u.status_summary.missed_commands;
        f[4] = m->u.status_summary.watchdog_trips;
        return 5;
    case MP_STATUS_FRAME_ERRORS:
        f[0] = m->u.status_frame_errors.counter; f[1] = m->u.status_frame_errors.bad_crc;
        f[2] = m->u.status_frame_errors.bad_length; f[3] = m->u.status_frame_errors.unknown_type;
        return 4;
    case MP_STATUS_SEQUENCE_ERRORS:
        f[0] = m->u.status_sequence_errors.counter; f[1] = m->u.status_sequence_errors.bad_field;
        f[2] = m->u.status_sequence_errors.counter_repeat;
        f[3] = m->u.status_sequence_errors.counter_jump;
        return 4;
    case MP_STATUS_VERSION:
        f[0] = m->u.status_version.counter; f[1] = m->u.status_version.fw_major;
        f[2] = m->u.status_version.fw_minor; f[3] = m->u.status_version.fw_patch;
        f[4] = m->u.status_version.proto_major; f[5] = m->u.status_version.proto_minor;
        f[6] = m->u.status_version.watchdog_ms;
        return 7;
    }
    return 0;
}

/* Fill a message from fields; values must fit the C field types (the tests ensure it). */
static int set_fields(mp_message *m, int kind, const long f[8])
{
    memset(m, 0, sizeof *m);
    m->kind = (mp_kind)kind;
    switch (kind) {
    case MP_CONTROL:
        m->u.control.counter = (uint8_t)f[0]; m->u.control.opcode = (uint8_t)f[1];
        m->u.control.arg = (uint16_t)f[2];
        return 3;
    case MP_CONTROL_REPLY:
        m->u.control_reply.counter = (uint8_t)f[0]; m->u.control_reply.opcode = (uint8_t)f[1];
        m->u.control_reply.result = (uint8_t)f[2]; m->u.control_reply.state = (uint8_t)f[3];
        m->u.control_reply.faults = (uint8_t)f[4]; m->u.control_reply.value = (uint16_t)f[5];
        return 6;
    case MP_COIL_COMMAND:
        m->u.coil_command.counter = (uint8_t)f[0];
        m->u.coil_command.answers_seq = (uint8_t)f[1];
        m->u.coil_command.upper_mv = (int16_t)f[2]; m->u.coil_command.lower_mv = (int16_t)f[3];
        m->u.coil_command.enable = (uint8_t)f[4];
        return 5;
    case MP_SENSOR_FRAME:
        m->u.sensor_frame.seq = (uint8_t)f[0]; m->u.sensor_frame.timestamp_us = (uint16_t)f[1];
        m->u.sensor_frame.upper_um = (uint16_t)f[2]; m->u.sensor_frame.lower_um = (uint16_t)f[3];
        m->u.sensor_frame.status = (uint8_t)f[4];
        return 5;
    case MP_STATUS_SUMMARY:
        m->u.status_summary.counter = (uint8_t)f[0]; m->u.status_summary.state = (uint8_t)f[1];
        m->u.status_summary.faults = (uint8_t)f[2];
        m->u.status_summary.missed_commands = (uint16_t)f[3];
        m->u.status_summary.watchdog_trips = (uint16_t)f[4];
        return 5;
    case MP_STATUS_FRAME_ERRORS:
        m->u.status_frame_errors.counter = (uint8_t)f[0];
        m->u.status_frame_errors.bad_crc = (uint16_t)f[1];
        m->u.status_frame_errors.bad_length = (uint16_t)f[2];
        m->u.status_frame_errors.unknown_type = (uint16_t)f[3];
        return 4;
    case MP_STATUS_SEQUENCE_ERRORS:
        m->u.status_sequence_errors.counter = (uint8_t)f[0];
        m->u.status_sequence_errors.bad_field = (uint16_t)f[1];
        m->u.status_sequence_errors.counter_repeat = (uint16_t)f[2];
        m->u.status_sequence_errors.counter_jump = (uint16_t)f[3];
        return 4;
    case MP_STATUS_VERSION:
        m->u.status_version.counter = (uint8_t)f[0];
        m->u.status_version.fw_major = (uint8_t)f[1];
        m->u.status_version.fw_minor = (uint8_t)f[2];
        m->u.status_version.fw_patch = (uint8_t)f[3];
        m->u.status_version.proto_major = (uint8_t)f[4];
        m->u.status_version.proto_minor = (uint8_t)f[5];
        m->u.status_version.watchdog_ms = (uint8_t)f[6];
        return 7;
    }
    return -1;
}

static void print_msg(FILE *out, const mp_message *m)
{
    long f[8];
    int n = fields_of(m, f), i;
    fprintf(out, "%d", (int)m->kind);
    for (i = 0; i < n; ++i) {
        fprintf(out, " %ld", f[i]);
    }
}

static void print_hex(const uint8_t *p, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        printf("%02x", p[i]);
    }
}

static size_t parse_hex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    unsigned v;
    if (s[0] == '-') {
        return 0;
    }
    while (s[0] && s[1] && n < cap && sscanf(s, "%2x", &v) == 1) {
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

static void print_counts(const uint32_t e[MP_NUM_REASONS])
{
    unsigned r;
    for (r = 1; r < MP_NUM_REASONS; ++r) {
        printf(" %lu", (unsigned long)e[r]);
    }
}

static int run_lines(void)
{
    static char line[65536];
    static uint8_t bytes[32768];
    reset_rx();
    while (fgets(line, sizeof line, stdin)) {
        char *tok = strtok(line, " \n");
        if (!tok) {
            continue;
        }
        if (tok[0] == 'E') {
            long f[8] = {0};
            int kind = atoi(strtok(NULL, " \n"));
            int node = atoi(strtok(NULL, " \n"));
            int i;
            mp_message m;
            uint16_t id;
            uint8_t payload[MP_CAN_LEN], wire[MP_SERIAL_WIRE_LEN];
            mp_reason r1, r2;
            for (i = 0; i < 8 && (tok = strtok(NULL, " \n")) != NULL; ++i) {
                f[i] = strtol(tok, NULL, 10);
            }
            set_fields(&m, kind, f);
            r1 = mp_encode_can(&m, (uint8_t)node, &id, payload);
            r2 = mp_encode_serial(&m, wire);
            if (r1 != MP_OK || r2 != MP_OK) {
                printf("E ERR %d %d\n", (int)r1, (int)r2);
                continue;
            }
            printf("E %u ", (unsigned)id);
            print_hex(payload, MP_CAN_LEN);
            putchar(' ');
            print_hex(wire, MP_SERIAL_WIRE_LEN);
            putchar('\n');
        } else if (tok[0] == 'R') {
            reset_rx();
        } else if (tok[0] == 'F') {
            unsigned long id = strtoul(strtok(NULL, " \n"), NULL, 10);
            size_t n = parse_hex(strtok(NULL, " \n"), bytes, sizeof bytes);
            mp_message m;
            mp_can_rx *r = &rx[id & MP_NODE_MASK];
            if (mp_can_rx_feed(r, (uint32_t)id, bytes, n, &m)) {
                printf("F OK ");
                print_msg(stdout, &m);
                printf(" %lu\n", id & MP_NODE_MASK);
            } else {
                printf("F ERR %d\n", (int)r->last_error);
            }
        } else if (tok[0] == 'S') {
            size_t n = parse_hex(strtok(NULL, " \n"), bytes, sizeof bytes), i;
            mp_stream s;
            mp_message m;
            mp_stream_init(&s);
            for (i = 0; i < n; ++i) {
                if (mp_stream_feed(&s, bytes[i], &m)) {
                    printf("S M ");
                    print_msg(stdout, &m);
                    putchar('\n');
                }
            }
            printf("S END");
            print_counts(s.errors);
            putchar('\n');
        }
        fflush(stdout);
    }
    return 0;
}

static int run_fuzz(const char *serial_path, const char *can_path)
{
    FILE *fs = fopen(serial_path, "rb"), *fc = fopen(can_path, "rb");
    mp_stream s;
    mp_message m;
    int c;
    unsigned char hdr[3];
    uint8_t data[256];
    uint32_t can_errors[MP_NUM_REASONS] = {0}, can_received = 0;
    unsigned r;
    if (!fs || !fc) {
        fprintf(stderr, "cannot open corpus files\n");
        return 2;
    }
    mp_stream_init(&s);
    while ((c = fgetc(fs)) != EOF) {
        if (mp_stream_feed(&s, (uint8_t)c, &m)) {
            print_msg(stdout, &m);
            putchar('\n');
        }
    }
    printf("SERIAL END %lu", (unsigned long)s.received);
    print_counts(s.errors);
    putchar('\n');
    reset_rx();
    while (fread(hdr, 1, 3, fc) == 3) {
        unsigned id = (unsigned)hdr[0] | ((unsigned)hdr[1] << 8);
        size_t len = hdr[2];
        /* exact-size heap copy so ASan sees any read past the frame's end */
        uint8_t *buf = (uint8_t *)malloc(len ? len : 1);
        if (!buf || fread(data, 1, len, fc) != len) {
            free(buf);
            break;
        }
        memcpy(buf, data, len);
        if (mp_can_rx_feed(&rx[id & MP_NODE_MASK], id, buf, len, &m)) {
            print_msg(stdout, &m);
            printf(" %u\n", id & MP_NODE_MASK);
        }
        free(buf);
    }
    for (r = 0; r < 64; ++r) {
        unsigned k;
        can_received += rx[r].received;
        for (k = 0; k < MP_NUM_REASONS; ++k) {
            can_errors[k] += rx[r].errors[k];
        }
    }
    printf("CAN END %lu", (unsigned long)can_received);
    print_counts(can_errors);
    putchar('\n');
    fclose(fs);
    fclose(fc);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc == 4 && strcmp(argv[1], "fuzz") == 0) {
        return run_fuzz(argv[2], argv[3]);
    }
    return run_lines();
}
