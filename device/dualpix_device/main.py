"""Board entry point: MicroPython runs main.py at boot; it starts the dualpix command loop.

It lives in the package so that an installed dualpix has it, but belongs in the board's root,
next to the dualpix_device package (``dualpix firmware uf2`` puts it there; see
docs/hardware.md); nothing imports it. Options of board_pico.build: link="hid" for USB HID,
sensor="ads1115" for the I2C ADC, watchdog_ms=0 to leave the watchdog off while developing.

Ctrl-C is off from the first line: a host that opens the port as soon as USB enumerates sends
HELLO, whose frame holds 0x03, while the imports below still run, and the REPL would take that
byte for Ctrl-C. It comes back when the firmware does not run (safe mode) or stops.
"""

import micropython

micropython.kbd_intr(-1)
try:
    from dualpix_device.board_pico import main

    main()
finally:
    micropython.kbd_intr(3)
