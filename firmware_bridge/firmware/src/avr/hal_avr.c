/* hal_avr.c - hal.h for the ATmega328P at 16 MHz.
 *
 * Pin map: PB1 = OC1A sync output (Arduino D9), PB0 = ICP1 photodiode input
 * (Arduino D8), PD0/PD1 = UART RX/TX at 500 kbaud (uart_avr.c).
 *
 * Timebase: Timer1 in normal mode, prescaler 8: one tick = 0.5 us; the
 * overflow interrupt (every 32.768 ms) extends it to 32-bit microseconds.
 *
 * Sync output: every edge is made by the output-compare unit (COM1A set or
 * clear on match), never by software, so pulse width does not depend on
 * main-loop latency. Edges wait in a FIFO whose OCR1A/COM1A values are
 * computed when they are pushed; the COMPA interrupt only copies the next
 * entry into the timer (a few dozen cycles), which must happen within the
 * 10 us minimum between edges. Between edges, and while an edge more than
 * one timer period away waits through "skip" matches, OC1A is disconnected
 * (COM1A = 0) and PORTB1 mirrors the current level, so the pin holds it.
 * (Keeping OC1A disconnected while idle also avoids simavr 1.6 applying
 * PWM-mode overflow actions to OC1A in normal mode.)
 *
 * Photodiode: input capture on ICP1 with the noise canceller (4 cycles,
 * 0.25 us, of delay), edge select re-armed from the pin level after each
 * capture so that both edges are caught.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <avr/eeprom.h>

#include "../hal.h"
#include "hal_avr.h"
#include "timebase.h"

#define DEFAULT_DEVICE_ID 0x56504731UL /* "VPG1" */
#define COM_CLEAR (_BV(COM1A1))
#define COM_SET (_BV(COM1A1) | _BV(COM1A0))
#define PD_RING 8u
/* An edge pushed to an idle output needs this many ticks (8 us) to reach the timer. */
#define MIN_LEAD_TICKS 16u
/* Edges this close (8 ms) to the previous one are checked for a missed match. */
#define NEAR_TICKS 0x4000u

typedef struct avr_edge {
    uint16_t ocr;  /* OCR1A value: low 16 bits of the edge tick */
    uint8_t skip;  /* matches to wait through before this one */
    uint8_t com;   /* TCCR1A for the edge itself */
    uint8_t level; /* physical pin level after the edge */
    uint8_t near;  /* due within NEAR_TICKS of the previous edge: may be missed if the ISR is late */
} avr_edge_t;

typedef struct avr_pd {
    uint8_t rising;
    uint32_t t_us;
    uint32_t count;
} avr_pd_t;

volatile uint32_t g_ovf;
volatile uint8_t g_wake;

static avr_edge_t g_fifo[HAL_OUT_DEPTH];
static volatile uint8_t g_fifo_head, g_fifo_tail;
static volatile uint8_t g_armed, g_skip, g_cur_com, g_cur_level;
static volatile uint32_t g_done;
static volatile uint16_t g_late_edges; /* edges made in software after a missed match */
static uint32_t g_last_tick;  /* tick of the last pushed edge */
static uint8_t g_last_level;  /* physical level after the last pushed edge */
static uint8_t g_active_low;


static volatile avr_pd_t g_pd[PD_RING];
static volatile uint8_t g_pd_head, g_pd_tail;
static volatile uint32_t g_pd_count;

static inline __attribute__((always_inline)) uint32_t ticks_now_locked(void)
{
    uint16_t t = TCNT1;
    return (ovf_at(t) << 16) | t;
}

ISR(TIMER1_OVF_vect)
{
    g_ovf++;
    g_wake = 1;
}

static inline __attribute__((always_inline)) void edge_load(const avr_edge_t *e)
{
    TCCR1A = 0; /* disconnected while OCR1A changes: PORTB1 holds the level */
    OCR1A = e->ocr;
    g_skip = e->skip;
    g_cur_com = e->com;
    g_cur_level = e->level;
    TCCR1A = e->skip ? 0u : e->com;
}

static inline __attribute__((always_inline)) void pin_mirror(uint8_t level)
{
    if (level)
        PORTB |= _BV(PB1);
    else
        PORTB &= (uint8_t)~_BV(PB1);
}

/* 1 if the compare value in OCR1A is already behind TCNT1 (the match was missed). */
static inline __attribute__((always_inline)) uint8_t edge_missed(void)
{
    uint16_t behind = (uint16_t)(TCNT1 - OCR1A);
    return (uint16_t)(behind - 1u) < 0x7FFFu;
}

ISR(TIMER1_COMPA_vect)
{
    uint8_t skip = g_skip;
    if (skip) {
        g_skip = --skip;
        if (!skip)
            TCCR1A = g_cur_com;
        return;
    }
    uint8_t level = g_cur_level; /* the timer has just made this edge */
    for (;;) {
        pin_mirror(level);
        g_done++;
        uint8_t tail = g_fifo_tail;
        if (tail == g_fifo_head) {
            TCCR1A = 0;
            TIMSK1 &= (uint8_t)~_BV(OCIE1A);
            g_armed = 0;
            break;
        }
        const avr_edge_t *e = &g_fifo[tail];
        g_fifo_tail = (uint8_t)((tail + 1u) & (HAL_OUT_DEPTH - 1u));
        edge_load(e);
        if (!e->near || !edge_missed())
            break;
        /* Too late for the timer (this ISR ran after the next edge's time):
         * make the edge now, in software, and go on with the one after. */
        TCCR1C = _BV(FOC1A); /* OC1A register = level, for the next connection */
        level = e->level;
        pin_mirror(level); /* PORTB1 first: once OC1A lets go the pin follows it (no glitch) */
        TCCR1A = 0;
        g_late_edges++;
    }
    g_wake = 1;
}

ISR(TIMER1_CAPT_vect)
{
    uint16_t icr = ICR1;
    uint8_t rising = (TCCR1B & _BV(ICES1)) ? 1u : 0u;
    if (PINB & _BV(PB0))
        TCCR1B &= (uint8_t)~_BV(ICES1); /* high now: wait for the falling edge */
    else
        TCCR1B |= _BV(ICES1);
    if (TIFR1 & _BV(ICF1))
        TIFR1 = _BV(ICF1); /* changing ICES1 may set ICF1; write only then (see below) */
    uint32_t count = ++g_pd_count;
    uint8_t next = (uint8_t)((g_pd_head + 1u) & (PD_RING - 1u));
    if (next != g_pd_tail) {
        volatile avr_pd_t *p = &g_pd[g_pd_head];
        p->rising = rising;
        p->t_us = us_of(ovf_at(icr), icr);
        p->count = count;
        g_pd_head = next;
    }
    g_wake = 1;
}

static void timer_init(void)
{
    TCCR1A = 0;
    TCCR1B = _BV(ICNC1) | _BV(CS11); /* normal mode, clk/8, noise canceller */
    if (!(PINB & _BV(PB0)))
        TCCR1B |= _BV(ICES1);
    TIFR1 = _BV(ICF1) | _BV(OCF1A) | _BV(TOV1);
    TIMSK1 = _BV(TOIE1) | _BV(ICIE1);
}

void hal_avr_init(void)
{
    MCUSR = 0;
    wdt_disable();
    PORTB &= (uint8_t)~(_BV(PB1) | _BV(PB0)); /* sync idle low, no pull-up on ICP1 */
    DDRB |= _BV(PB1);
    timer_init();
    hal_avr_uart_init();
    set_sleep_mode(SLEEP_MODE_IDLE);
    wdt_enable(WDTO_250MS);
}

void hal_avr_wait(void)
{
    wdt_reset();
    cli();
    if (!g_wake) {
        sleep_enable();
        sei(); /* the instruction after SEI runs first: no lost wake-up */
        sleep_cpu();
        sleep_disable();
    }
    g_wake = 0;
    sei();
}

uint32_t hal_now_us(void)
{
    uint8_t s = SREG;
    cli();
    uint16_t t = TCNT1;
    uint32_t us = us_of(ovf_at(t), t);
    SREG = s;
    return us;
}

uint32_t hal_out_lead_us(void)
{
    /* Pushing the leading and then the trailing edge of a pulse takes ~40 us
     * at 16 MHz; the trailing edge must be queued before the leading one is
     * made, so the first edge is scheduled this far ahead. */
    return 100u;
}

uint8_t hal_out_free(void)
{
    uint8_t s = SREG;
    cli();
    uint8_t used = (uint8_t)((g_fifo_head - g_fifo_tail) & (HAL_OUT_DEPTH - 1u));
    SREG = s;
    return (uint8_t)(HAL_OUT_DEPTH - 1u - used);
}

uint32_t hal_out_push(uint32_t t_us, uint8_t active)
{
    uint8_t level = (uint8_t)((active ? 1u : 0u) ^ g_active_low);
    uint32_t target = t_us << 1;
    avr_edge_t e;
    /* An edge to the level the pin already has (a barcode's end marker)
     * leaves OC1A disconnected: the match is only counted. */
    e.com = level == g_last_level ? 0u : (level ? COM_SET : COM_CLEAR);
    e.level = level;
    e.ocr = (uint16_t)target;
    e.skip = (uint8_t)((target - g_last_tick - 1u) >> 16); /* if the output is busy */
    e.near = (target - g_last_tick) < NEAR_TICKS;
    uint8_t s = SREG;
    cli();
    if (g_armed) {
        /* the COMPA interrupt loads it after the previous edge */
        uint8_t head = g_fifo_head;
        g_fifo[head] = e;
        g_fifo_head = (uint8_t)((head + 1u) & (HAL_OUT_DEPTH - 1u));
    } else {
        uint32_t now = ticks_now_locked();
        if ((int32_t)(target - now) < (int32_t)MIN_LEAD_TICKS) {
            uint32_t later = (now + MIN_LEAD_TICKS + 1u) & ~1UL; /* even: whole microseconds */
            t_us += (later - target) >> 1;
            target = later;
            e.ocr = (uint16_t)target;
        }
        e.skip = (uint8_t)((target - now - 1u) >> 16);
        e.near = 0;
        edge_load(&e);
        /* Drop a stale match flag. Written only when set: simavr 1.6 can lose
         * another pending timer interrupt on a TIFR1 write. */
        if (TIFR1 & _BV(OCF1A))
            TIFR1 = _BV(OCF1A);
        TIMSK1 |= _BV(OCIE1A);
        g_armed = 1;
    }
    g_last_tick = target;
    g_last_level = level;
    SREG = s;
    return t_us;
}

uint32_t hal_out_done(void)
{
    uint8_t s = SREG;
    cli();
    uint32_t d = g_done;
    SREG = s;
    return d;
}

uint32_t hal_out_safe(uint8_t active_low)
{
    uint8_t s = SREG;
    cli();
    TIMSK1 &= (uint8_t)~_BV(OCIE1A);
    g_fifo_head = g_fifo_tail = 0;
    g_armed = 0;
    g_skip = 0;
    g_active_low = active_low ? 1u : 0u;
    g_last_level = g_active_low;
    /* Force OC1A to the idle level (FOC1A), so that it is idle when it is
     * next connected, then disconnect it: the pin follows PORTB1 = idle. */
    TCCR1A = g_active_low ? COM_SET : COM_CLEAR;
    TCCR1C = _BV(FOC1A);
    pin_mirror(g_active_low);
    TCCR1A = 0;
    if (TIFR1 & _BV(OCF1A))
        TIFR1 = _BV(OCF1A);
    uint32_t d = g_done;
    SREG = s;
    return d;
}

uint8_t hal_pd_pop(uint8_t *rising, uint32_t *t_us, uint32_t *count)
{
    uint8_t s = SREG;
    cli();
    uint8_t got = g_pd_tail != g_pd_head;
    if (got) {
        volatile avr_pd_t *p = &g_pd[g_pd_tail];
        *rising = p->rising;
        *t_us = p->t_us;
        *count = p->count;
        g_pd_tail = (uint8_t)((g_pd_tail + 1u) & (PD_RING - 1u));
    }
    SREG = s;
    return got;
}

uint32_t hal_device_id(void)
{
    uint32_t id = eeprom_read_dword((const uint32_t *)0);
    return id == 0xFFFFFFFFUL ? DEFAULT_DEVICE_ID : id;
}

uint32_t hal_cpu_hz(void)
{
    return F_CPU;
}
