/* hal_avr.h - ATmega328P board setup beyond hal.h (init, sleep). */
#ifndef VPG_HAL_AVR_H
#define VPG_HAL_AVR_H

/* Timer1, UART, pins, watchdog. Call once with interrupts disabled. */
void hal_avr_init(void);

/* UART at 500 kbaud with its interrupts (uart_avr.c). */
void hal_avr_uart_init(void);

/* Sleep (idle mode) until an interrupt has work for the main loop, then
 * clear the work flag. Resets the watchdog. */
void hal_avr_wait(void);

#endif
