/* uart_avr.c - interrupt-driven UART of the ATmega328P HAL: 500 kbaud 8N1
 * (U2X, UBRR 3: 0 % error at 16 MHz), RX ring 128 B with a receive time for
 * every 0x00 delimiter, TX ring 256 B written lock-free by the main loop. */
#include <avr/interrupt.h>
#include <avr/io.h>

#include "../hal.h"
#include "hal_avr.h"
#include "timebase.h"

#define UART_BAUD 500000UL
#define RX_RING 128u
#define TX_RING 256u
#define DELIM_RING 8u

static volatile uint8_t g_rx[RX_RING];
static volatile uint8_t g_rx_head, g_rx_tail, g_rx_overrun;
static volatile uint32_t g_delim_t[DELIM_RING];
static volatile uint8_t g_delims; /* delimiters stored by the ISR */
static uint8_t g_delims_read;
static volatile uint8_t g_tx[TX_RING];
static volatile uint8_t g_tx_head, g_tx_tail;

ISR(USART_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t b = UDR0;
    if (status & (_BV(DOR0) | _BV(FE0)))
        g_rx_overrun = 1;
    uint8_t next = (uint8_t)((g_rx_head + 1u) & (RX_RING - 1u));
    if (next == g_rx_tail) {
        g_rx_overrun = 1;
    } else {
        g_rx[g_rx_head] = b;
        g_rx_head = next;
        if (b == 0) {
            uint16_t t = TCNT1;
            g_delim_t[g_delims & (DELIM_RING - 1u)] = us_of(ovf_at(t), t);
            g_delims++;
        }
    }
    g_wake = 1;
}

ISR(USART_UDRE_vect)
{
    uint8_t tail = g_tx_tail;
    if (tail == g_tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = g_tx[tail];
    g_tx_tail = (uint8_t)(tail + 1u);
}

void hal_avr_uart_init(void)
{
    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)(F_CPU / (8UL * UART_BAUD) - 1UL);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

uint8_t hal_rx_pop(uint8_t *byte, uint32_t *t_us)
{
    uint8_t s = SREG;
    cli();
    uint8_t got = g_rx_tail != g_rx_head;
    if (got) {
        uint8_t b = g_rx[g_rx_tail];
        g_rx_tail = (uint8_t)((g_rx_tail + 1u) & (RX_RING - 1u));
        *byte = b;
        if (b == 0) {
            /* the ISR kept the last DELIM_RING delimiter times */
            uint8_t behind = (uint8_t)(g_delims - g_delims_read);
            if (behind <= DELIM_RING)
                *t_us = g_delim_t[g_delims_read & (DELIM_RING - 1u)];
            else
                *t_us = us_of(ovf_at(TCNT1), TCNT1);
            g_delims_read++;
        } else {
            *t_us = 0; /* only delimiters carry a time (hal.h) */
        }
    }
    SREG = s;
    return got;
}

uint8_t hal_rx_overrun(void)
{
    uint8_t s = SREG;
    cli();
    uint8_t o = g_rx_overrun;
    g_rx_overrun = 0;
    SREG = s;
    return o;
}

uint8_t hal_tx_write(const uint8_t *bytes, uint8_t n)
{
    /* Single producer (main loop), single consumer (UDRE interrupt): no
     * interrupt lock, so the copy never delays the timer interrupts. */
    uint8_t head = g_tx_head;
    uint8_t used = (uint8_t)(head - g_tx_tail);
    if ((uint16_t)used + n > TX_RING - 1u)
        return 0;
    for (uint8_t i = 0; i < n; i++)
        g_tx[(uint8_t)(head + i)] = bytes[i];
    g_tx_head = (uint8_t)(head + n);
    UCSR0B |= _BV(UDRIE0); /* the interrupt only ever clears it when the ring is empty */
    return 1;
}

