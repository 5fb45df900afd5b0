/* main_host.c - vpigeon-fw-host: the firmware core as a virtual device on a
 * pseudo-terminal. Prints the pty slave path as its first stdout line, then
 * serves until SIGTERM or SIGINT. Time is CLOCK_MONOTONIC in microseconds;
 * the sync output and the photodiode are the simulated board of hal_sim.c.
 *
 * SIGUSR1 is the reset button: the device reboots with the pty open (clock
 * restarted unless --monotonic-clock, configuration and queues lost, output
 * idle), like a board whose USB bridge stays enumerated across an MCU reset.
 * What the board did before the press stands: the main loop first catches up
 * with the edges due by then (and sends their ACK_MASKs), as a board's main loop,
 * which never sleeps past an edge, would have; pulses still to come are lost
 * with their ACK_MASKs. SIGTERM (power off) ends the same way.
 *
 * Options:
 *   --photodiode-latency-us N  simulated display: photodiode edge N us after
 *                              each active sync edge (patch toggles per frame)
 *   --photodiode-jitter-us J   add 0..J us of uniform jitter (seeded)
 *   --edges FILE               write "t_us,level" for every sync pin edge
 *   --device-id N              INFO.device_id (default 0x56504731)
 *   --clock-offset-us N        device clock at start (default 0; try 4294000000
 *                              to cross the 32-bit wrap after ~16 min)
 *   --monotonic-clock          device clock = CLOCK_MONOTONIC in us (low 32 bits)
 *                              plus the offset, instead of time since start: its
 *                              ACK_MASK and edge times then read as host monotonic time
 *                              (benchmarks/bridge_pty.py measures pulse -> edge so)
 *   --seed N                   jitter seed
 */
#define _XOPEN_SOURCE 700
#define _DEFAULT_SOURCE
#define _GNU_SOURCE /* ppoll */

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../core/fw.h"
#include "../sim/hal_sim.h"

static volatile sig_atomic_t g_stop;
static volatile sig_atomic_t g_reset;
static uint64_t g_boot_us;
static uint32_t g_offset_us;
static int g_monotonic_clock;

static uint64_t monotonic_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

static uint32_t host_clock_us(void)
{
    return (uint32_t)(monotonic_us() - g_boot_us) + g_offset_us;
}

static void on_signal(int sig)
{
    if (sig == SIGUSR1)
        g_reset = 1;
    else
        g_stop = 1;
}

static int usage(const char *prog)
{
    fprintf(stderr,
            "usage: %s [--photodiode-latency-us N] [--photodiode-jitter-us J] [--edges FILE]\n"
            "          [--device-id N] [--clock-offset-us N] [--monotonic-clock] [--seed N]\n",
            prog);
    return 2;
}

static int parse_args(int argc, char **argv, sim_params_t *p)
{
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : 0;
        if (!strcmp(a, "--monotonic-clock")) {
            g_monotonic_clock = 1;
            continue;
        }
        if (!v)
            return usage(argv[0]);
        if (!strcmp(a, "--photodiode-latency-us"))
            p->pd_latency_us = (int32_t)strtol(v, 0, 0);
        else if (!strcmp(a, "--photodiode-jitter-us"))
            p->pd_jitter_us = (uint32_t)strtoul(v, 0, 0);
        else if (!strcmp(a, "--device-id"))
            p->device_id = (uint32_t)strtoul(v, 0, 0);
        else if (!strcmp(a, "--clock-offset-us"))
            g_offset_us = (uint32_t)strtoul(v, 0, 0);
        else if (!strcmp(a, "--seed"))
            p->seed = (uint32_t)strtoul(v, 0, 0);
        else if (!strcmp(a, "--edges")) {
            p->edge_log = fopen(v, "w");
            if (!p->edge_log) {
                fprintf(stderr, "vpigeon-fw-host: cannot write edge file %s: %s\n", v, strerror(errno));
                return 2;
            }
        } else
            return usage(argv[0]);
        i++;
    }
    return 0;
}

/* Open a pty in raw mode. Returns the master fd; *slave_fd stays open so
 * that the master never reads EIO while no client has the port open. */
static int open_pty(int *slave_fd, char *path, size_t path_len)
{
    int m = posix_openpt(O_RDWR | O_NOCTTY);
    if (m < 0 || grantpt(m) < 0 || unlockpt(m) < 0 || !ptsname(m))
        return -1;
    snprintf(path, path_len, "%s", ptsname(m));
    *slave_fd = open(path, O_RDWR | O_NOCTTY);
    if (*slave_fd < 0)
        return -1;
    struct termios tio;
    if (tcgetattr(*slave_fd, &tio) == 0) {
        cfmakeraw(&tio);
        tcsetattr(*slave_fd, TCSANOW, &tio);
    }
    fcntl(m, F_SETFL, fcntl(m, F_GETFL) | O_NONBLOCK);
    return m;
}

static void pump_tx(int fd)
{
    uint8_t buf[512];
    uint16_t n;
    while ((n = sim_tx_take(buf, sizeof buf)) > 0) {
        ssize_t w = write(fd, buf, n);
        if (w < (ssize_t)n) {
            sim_tx_unget((uint16_t)(n - (w > 0 ? w : 0)));
            return; /* the pty is full: keep the rest for later */
        }
    }
}

/* Until the next scheduled edge or photodiode event (at most 5 ms), to the
 * microsecond, so that an edge's ACK_MASK leaves when the edge happens. */
static struct timespec poll_timeout(void)
{
    uint32_t t;
    int32_t dt = 5000;
    if (sim_next_event_us(&t)) {
        dt = (int32_t)(t - hal_now_us());
        dt = dt < 0 ? 0 : dt > 5000 ? 5000 : dt;
    }
    struct timespec ts = {0, (long)dt * 1000L};
    return ts;
}

/* The main loop's pass at the instant of a reset or power-off: edges due by
 * now are accounted (ACK_MASK sent) and the replies written, before the state goes. */
static void catch_up(int fd, fw_t *fw)
{
    fw_poll(fw);
    pump_tx(fd);
}

/* The reset button (SIGUSR1): output idle, then power-on state. */
static void reboot(int fd, fw_t *fw, const sim_params_t *p)
{
    catch_up(fd, fw);
    hal_out_safe(fw->cfg.polarity);
    if (!g_monotonic_clock)
        g_boot_us = monotonic_us();
    sim_init(p, host_clock_us);
    fw_init(fw);
}

static void serve(int fd, fw_t *fw, const sim_params_t *p)
{
    uint8_t buf[512];
    while (!g_stop) {
        if (g_reset) {
            g_reset = 0;
            reboot(fd, fw, p);
        }
        struct pollfd pfd = {fd, POLLIN, 0};
        struct timespec timeout = poll_timeout();
        int r = ppoll(&pfd, 1, &timeout, 0);
        if (r > 0 && (pfd.revents & POLLIN)) {
            ssize_t n = read(fd, buf, sizeof buf);
            if (n > 0)
                sim_rx_feed(buf, (uint16_t)n, hal_now_us());
        }
        fw_poll(fw);
        fw_poll(fw);
        pump_tx(fd);
    }
}

int main(int argc, char **argv)
{
    sim_params_t p = {0x56504731u, -1, 0u, 1u, 0};
    int rc = parse_args(argc, argv, &p);
    if (rc)
        return rc;
    g_boot_us = g_monotonic_clock ? 0u : monotonic_us();
    sim_init(&p, host_clock_us);
    int slave = -1;
    char path[128];
    int fd = open_pty(&slave, path, sizeof path);
    if (fd < 0) {
        fprintf(stderr, "vpigeon-fw-host: cannot open a pty: %s\n", strerror(errno));
        return 1;
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, 0);
    sigaction(SIGINT, &sa, 0);
    sigaction(SIGUSR1, &sa, 0);
    static fw_t fw;
    fw_init(&fw);
    printf("%s\n", path);
    fflush(stdout);
    serve(fd, &fw, &p);
    catch_up(fd, &fw);
    hal_out_safe(fw.cfg.polarity);
    if (p.edge_log)
        fclose(p.edge_log);
    close(slave);
    close(fd);
    return 0;
}
