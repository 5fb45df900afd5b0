/* main.c - ATmega328P firmware entry: the portable core's main loop, with
 * the CPU asleep (idle mode) whenever no interrupt has brought work. */
#include <avr/interrupt.h>

#include "../core/fw.h"
#include "hal_avr.h"

static fw_t g_fw;

int main(void)
{
    cli();
    hal_avr_init();
    fw_init(&g_fw);
    sei();
    for (;;) {
        fw_poll(&g_fw);
        hal_avr_wait();
    }
}
