/* vpigeon_simavr.c - vpigeon-simavr: runs the real AVR firmware ELF in
 * simavr (Debian libsimavr-dev) with its UART bridged to a pseudo-terminal.
 * Prints the pty slave path as its first stdout line, then runs until SIGTERM
 * or SIGINT (or --max-seconds of simulated time).
 *
 *   --elf FILE                 firmware (default: avr/vpigeon-fw.elf next to this binary)
 *   --speed X                  simulated seconds per real second (default 1 =
 *                              real time; 0 = as fast as possible)
 *   --edges FILE               "cycle,level" for every change of the sync pin PB1/OC1A
 *   --uart-log FILE            "cycle,dir,byte" (dir rx = into the AVR, tx = out of it)
 *   --photodiode-latency-us N  simulated display: toggle the photodiode input
 *                              ICP1/PB0 N us after each rising sync edge
 *   --max-seconds S            stop after S simulated seconds
 *
 * The UART bridge is written here rather than using libsimavrparts' uart_pty,
 * because that part prints to stdout, runs its own thread and makes a fixed
 * /tmp/simavr-uart0 symlink, so two harnesses could not run side by side. Bytes
 * are exchanged from a cycle timer every POLL_US of simulated time, which also
 * paces the simulation against CLOCK_MONOTONIC.
 */
#define _GNU_SOURCE

#include <errno.h>
#include <fcntl.h>
#include <libgen.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"

#define POLL_US 50u
#define PD_SLOTS 32u
#define BUF_BYTES 8192u

typedef struct harness {
    avr_t *avr;
    int pty;
    int slave;
    double speed;
    uint64_t max_cycles;
    uint64_t real_start_ns;
    uint64_t cycle_start;
    FILE *edges;
    FILE *uart_log;
    int32_t pd_latency_us;
    avr_irq_t *uart_in;
    avr_irq_t *pd_pin;
    int xon;
    uint8_t in[BUF_BYTES];
    unsigned in_len, in_pos;
    uint8_t out[BUF_BYTES];
    unsigned out_len;
    int sync_level;
    int pd_level;
    uint64_t pd_at[PD_SLOTS]; /* 0 = free slot */
} harness_t;

static volatile sig_atomic_t g_stop;
static harness_t H;

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

static uint64_t mono_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

static void quiet_logger(avr_t *avr, const int level, const char *fmt, va_list ap)
{
    if (level <= LOG_ERROR && (!avr || level <= avr->log))
        vfprintf(stderr, fmt, ap);
}

static void no_sleep(avr_t *avr, avr_cycle_count_t how_long)
{
    (void)avr;
    (void)how_long; /* pacing is done in the poll timer */
}

/* ---- UART bridge ---------------------------------------------------- */

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (H.uart_log)
        fprintf(H.uart_log, "%llu,tx,%u\n", (unsigned long long)H.avr->cycle, value & 0xFFu);
    if (H.out_len < BUF_BYTES)
        H.out[H.out_len++] = (uint8_t)value;
}

static void uart_xon_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    H.xon = 1;
}

static void uart_xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    H.xon = 0;
}

static void uart_feed(void)
{
    while (H.xon && H.in_pos < H.in_len) {
        uint8_t b = H.in[H.in_pos++];
        if (H.uart_log)
            fprintf(H.uart_log, "%llu,rx,%u\n", (unsigned long long)H.avr->cycle, b);
        avr_raise_irq(H.uart_in, b);
    }
    if (H.in_pos == H.in_len)
        H.in_pos = H.in_len = 0;
}

static void pty_exchange(void)
{
    if (H.in_len < BUF_BYTES) {
        ssize_t n = read(H.pty, H.in + H.in_len, BUF_BYTES - H.in_len);
        if (n > 0)
            H.in_len += (unsigned)n;
    }
    uart_feed();
    if (H.out_len) {
        ssize_t w = write(H.pty, H.out, H.out_len);
        if (w > 0) {
            memmove(H.out, H.out + w, H.out_len - (unsigned)w);
            H.out_len -= (unsigned)w;
        }
    }
}

/* ---- sync pin and photodiode ---------------------------------------- */

static avr_cycle_count_t pd_fire(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr;
    (void)when;
    uint64_t *slot = param;
    *slot = 0;
    H.pd_level ^= 1;
    avr_raise_irq(H.pd_pin, (uint32_t)H.pd_level);
    return 0;
}

static void pd_schedule(uint64_t delay_cycles)
{
    for (unsigned i = 0; i < PD_SLOTS; i++) {
        if (!H.pd_at[i]) {
            H.pd_at[i] = H.avr->cycle + delay_cycles;
            avr_cycle_timer_register(H.avr, delay_cycles, pd_fire, &H.pd_at[i]);
            return;
        }
    }
}

static void sync_pin_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    int level = (int)(value & 1u);
    if (level == H.sync_level)
        return;
    H.sync_level = level;
    if (H.edges)
        fprintf(H.edges, "%llu,%d\n", (unsigned long long)H.avr->cycle, level);
    if (level && H.pd_latency_us >= 0)
        pd_schedule((uint64_t)H.pd_latency_us * (H.avr->frequency / 1000000u));
}

/* ---- pacing ----------------------------------------------------------- */

static void pace(void)
{
    if (H.speed <= 0.0)
        return;
    double sim_ns = (double)(H.avr->cycle - H.cycle_start) * 1e9 / H.avr->frequency;
    int64_t ahead_ns = (int64_t)(sim_ns / H.speed) - (int64_t)(mono_ns() - H.real_start_ns);
    if (ahead_ns > 1000000) {
        struct pollfd pfd = {H.pty, POLLIN, 0};
        poll(&pfd, 1, (int)(ahead_ns / 1000000)); /* wake early when the host writes */
    }
}

static avr_cycle_count_t poll_timer(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)param;
    pty_exchange();
    pace();
    if (H.edges)
        fflush(H.edges);
    if (H.max_cycles && avr->cycle >= H.max_cycles)
        g_stop = 1;
    return when + (avr_cycle_count_t)POLL_US * (avr->frequency / 1000000u);
}

/* ---- setup ------------------------------------------------------------ */

static int open_pty(char *path, size_t len)
{
    int m = posix_openpt(O_RDWR | O_NOCTTY);
    if (m < 0 || grantpt(m) < 0 || unlockpt(m) < 0 || !ptsname(m))
        return -1;
    snprintf(path, len, "%s", ptsname(m));
    H.slave = open(path, O_RDWR | O_NOCTTY);
    if (H.slave < 0)
        return -1;
    struct termios tio;
    if (tcgetattr(H.slave, &tio) == 0) {
        cfmakeraw(&tio);
        tcsetattr(H.slave, TCSANOW, &tio);
    }
    fcntl(m, F_SETFL, fcntl(m, F_GETFL) | O_NONBLOCK);
    return m;
}

static void connect_irqs(avr_t *avr)
{
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP); /* bytes go to the pty only */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_t *out = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT);
    avr_irq_register_notify(out, uart_out_hook, 0);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            uart_xon_hook, 0);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            uart_xoff_hook, 0);
    H.uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1), sync_pin_hook, 0);
    H.pd_pin = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0);
}

static FILE *open_out(const char *path)
{
    FILE *f = fopen(path, "w");
    if (!f)
        fprintf(stderr, "vpigeon-simavr: cannot write %s: %s\n", path, strerror(errno));
    return f;
}

static int parse_args(int argc, char **argv, char *elf, size_t elf_len)
{
    for (int i = 1; i < argc; i += 2) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : 0;
        if (!v)
            return -1;
        if (!strcmp(a, "--elf"))
            snprintf(elf, elf_len, "%s", v);
        else if (!strcmp(a, "--speed"))
            H.speed = atof(v);
        else if (!strcmp(a, "--edges"))
            H.edges = open_out(v);
        else if (!strcmp(a, "--uart-log"))
            H.uart_log = open_out(v);
        else if (!strcmp(a, "--photodiode-latency-us"))
            H.pd_latency_us = (int32_t)strtol(v, 0, 0);
        else if (!strcmp(a, "--max-seconds"))
            H.max_cycles = (uint64_t)(atof(v) * 16e6);
        else
            return -1;
        if ((!strcmp(a, "--edges") && !H.edges) || (!strcmp(a, "--uart-log") && !H.uart_log))
            return -1;
    }
    return 0;
}

static void default_elf(char *elf, size_t len)
{
    char self[4096];
    ssize_t n = readlink("/proc/self/exe", self, sizeof self - 1);
    self[n > 0 ? n : 0] = 0;
    snprintf(elf, len, "%s/avr/vpigeon-fw.elf", dirname(self));
}

static avr_t *load(const char *elf)
{
    static elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "vpigeon-simavr: cannot read firmware %s\n", elf);
        return 0;
    }
    snprintf(fw.mmcu, sizeof fw.mmcu, "atmega328p");
    fw.frequency = 16000000u;
    avr_t *avr = avr_make_mcu_by_name(fw.mmcu);
    if (!avr)
        return 0;
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->sleep = no_sleep;
    return avr;
}

int main(int argc, char **argv)
{
    char elf[4096];
    H.speed = 1.0;
    H.pd_latency_us = -1;
    default_elf(elf, sizeof elf);
    if (parse_args(argc, argv, elf, sizeof elf) < 0) {
        fprintf(stderr, "usage: %s [--elf FILE] [--speed X] [--edges FILE] [--uart-log FILE]\n"
                        "          [--photodiode-latency-us N] [--max-seconds S]\n", argv[0]);
        return 2;
    }
    avr_global_logger_set(quiet_logger);
    H.avr = load(elf);
    if (!H.avr)
        return 1;
    char path[128];
    H.pty = open_pty(path, sizeof path);
    if (H.pty < 0) {
        fprintf(stderr, "vpigeon-simavr: cannot open a pty: %s\n", strerror(errno));
        return 1;
    }
    connect_irqs(H.avr);
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, 0);
    sigaction(SIGINT, &sa, 0);
    H.real_start_ns = mono_ns();
    H.cycle_start = H.avr->cycle;
    avr_cycle_timer_register(H.avr, POLL_US * 16u, poll_timer, 0);
    printf("%s\n", path);
    fflush(stdout);
    int state = cpu_Running;
    while (!g_stop && state != cpu_Done && state != cpu_Crashed)
        state = avr_run(H.avr);
    if (H.edges)
        fclose(H.edges);
    if (H.uart_log)
        fclose(H.uart_log);
    fprintf(stderr, "vpigeon-simavr: %llu cycles (%.3f s simulated), state %d\n",
            (unsigned long long)H.avr->cycle, H.avr->cycle / 16e6, state);
    return state == cpu_Crashed ? 1 : 0;
}
