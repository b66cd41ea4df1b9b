"""Board support for the Raspberry Pi Pico and Pico 2 (RP2040 / RP2350): the only ``machine`` user.

Wires the command loop to real hardware: the photodiode amplifier on ADC0 (GP26) or an ADS1115
on I2C0 (GP4 SDA, GP5 SCL), the trigger input on GP22 with an IRQ, the link over USB CDC
(``sys.stdin.buffer`` / ``sys.stdout.buffer``) or USB HID (``machine.USBDevice`` with
micropython-lib's ``usb-device-hid``, where the port has it), and the hardware watchdog.
Grounding GP14 at boot (safe mode) leaves the board at the REPL so ``mpremote`` can update files.
"""

import sys
import time

import machine

from dualpix_device import protocol as P
from dualpix_device.firmware import Firmware
from dualpix_device.links import ReportLink, StreamLink

try:
    import micropython
except ImportError:
    micropython = None

try:
    import select
except ImportError:
    select = None

ADC_PIN = 26
TRIGGER_PIN = 22
SAFE_PIN = 14
I2C_SDA_PIN = 4
I2C_SCL_PIN = 5
SMPS_MODE_PIN = 23
"""Not on the header: high puts the Pico's regulator in PWM mode, less ripple on the ADC (not on
a Pico W, where GPIO23 powers the radio)."""
I2C_FREQ = 400000
LABEL_FILE = "label.txt"
WATCHDOG_MS = 4000
"""Longer than the longest step (1 s settle + 1 s integration); the RP2040 allows 8388 ms."""
PICO_ADC_BITS = 12
PICO_ADC_RATE = 500000
PICO_ADC_SATURATION = 4032
"""98.5 % of full scale: a rail-to-rail op-amp on the 3.3 V rail clips near code 4064 when
ADC_VREF is that same rail, so full scale (4095) alone would never flag it."""

# Vendor-defined HID report descriptor: one 64-byte input and one 64-byte output report, no IDs.
# fmt: off
HID_REPORT_DESCRIPTOR = bytes(
    (
        0x06, 0x00, 0xFF,  # Usage Page (Vendor 0xFF00)
        0x09, 0x01,  # Usage (1)
        0xA1, 0x01,  # Collection (Application)
        0x15, 0x00,  # Logical Minimum (0)
        0x26, 0xFF, 0x00,  # Logical Maximum (255)
        0x75, 0x08,  # Report Size (8)
        0x95, 0x40,  # Report Count (64)
        0x09, 0x02,  # Usage (2)
        0x81, 0x02,  # Input (Data, Var, Abs)
        0x95, 0x40,  # Report Count (64)
        0x09, 0x03,  # Usage (3)
        0x91, 0x02,  # Output (Data, Var, Abs)
        0xC0,  # End Collection
    )
)
# fmt: on


ADC_BASE = 0x4004C000
TIMER_RAWL = 0x40054028
"""The RP2040's ADC registers (CS, then RESULT at +4) and the free-running microsecond timer's
low word (RP2040 datasheet, sections 4.9.6 and 4.6.5)."""
ADC_CS_EN = 1
ADC_CS_START_ONCE = 1 << 2
ADC_CS_AINSEL_SHIFT = 12

_WINDOW_SOURCE = """
@micropython.viper
def window(edge: int, settle: int, samples: int, interval: int, cs_word: int, adc: int,
           timer: int):
    cs = ptr32(adc)
    result = ptr32(adc + 4)
    clock = ptr32(timer)
    while ((int(clock[0]) - edge) & 0x3FFFFFFF) < settle:
        pass
    start = int(clock[0])
    total = 0
    peak = 0
    i = 0
    while i < samples:
        due = start + i * interval
        while int(clock[0]) - due < 0:
            pass
        cs[0] = cs_word
        while not (int(cs[0]) & 0x100):  # CS.READY
            pass
        value = int(result[0]) & 0xFFF
        total += value
        if value > peak:
            peak = value
        i += 1
    return (total, peak)
"""
"""One plane's reading as viper: settle after the edge (``ticks_us`` is the timer's low 30
bits), then the samples, the ADC started and read through its registers and spaced by the
timer: ~5 us a sample instead of ~40 us of bytecode around ``read_u16``. Compiled by the
board at import (as protocol's CRC), so mpy-cross needs no ``-march``; on the RP2040 only
(the RP2350's ADC and timer sit elsewhere)."""


def _compile_window():
    """The viper ``window`` function, or None where this port cannot compile it."""
    space = {}
    try:
        exec(_WINDOW_SOURCE, space)
    except Exception:  # a build without the native emitter
        return None
    return space["window"]


class PicoADC:
    """The RP2040/RP2350 SAR ADC: ``read_u16`` scales 12 bits to 16, so shift them back. On an
    RP2040, ``window`` takes a plane's samples in machine code."""

    bits = PICO_ADC_BITS
    rate = PICO_ADC_RATE
    saturation = PICO_ADC_SATURATION

    def __init__(self, pin=ADC_PIN):
        self._adc = machine.ADC(pin)
        self._adc.read_u16()  # enabled, and the pin's channel selected
        if "RP2040" in getattr(sys.implementation, "_machine", ""):
            self._window = _compile_window()
            start = ADC_CS_EN | ADC_CS_START_ONCE
            self._cs_word = start | ((pin - ADC_PIN) << ADC_CS_AINSEL_SHIFT)
            if self._window is not None:
                self.window = self._plane_window

    def read(self):
        return self._adc.read_u16() >> 4

    def _plane_window(self, edge_tick, settle_us, samples, interval_us):
        registers = (self._cs_word, ADC_BASE, TIMER_RAWL)
        return self._window(edge_tick, settle_us, samples, interval_us, *registers)


class PinTrigger:
    """A GPIO trigger input with an edge IRQ; the handler only counts (see Firmware.on_edge)."""

    def __init__(self, pin=TRIGGER_PIN):
        self._pin = machine.Pin(pin, machine.Pin.IN, machine.Pin.PULL_DOWN)

    def arm(self, edge, handler):
        flags = 0
        if edge & P.EDGE_RISING:
            flags |= machine.Pin.IRQ_RISING
        if edge & P.EDGE_FALLING:
            flags |= machine.Pin.IRQ_FALLING
        # hard: counted and timed at the edge even while viper code (a plane's window, the
        # CRC) runs, which a soft IRQ would wait for; the handler allocates nothing
        self._pin.irq(handler=lambda pin: handler(), trigger=flags, hard=True)

    def disarm(self):
        self._pin.irq(handler=None)


def cdc_link(stdin=None, stdout=None, raw=True):
    """The USB CDC serial port as a link; ``raw`` stops Ctrl-C (0x03, common in frames) from
    interrupting the firmware."""
    stdin = stdin or sys.stdin
    stdout = stdout or sys.stdout
    if raw and micropython is not None:
        micropython.kbd_intr(-1)
    poller = select.poll()
    poller.register(stdin, select.POLLIN)
    return StreamLink(getattr(stdin, "buffer", stdin), getattr(stdout, "buffer", stdout), poller)


def hid_link():
    """A USB HID link (64-byte reports), or None where the port lacks ``machine.USBDevice`` or
    ``usb-device-hid`` is not installed. The CDC REPL stays, so ``mpremote`` keeps working."""
    if not hasattr(machine, "USBDevice"):
        return None
    try:
        import usb.device
        from usb.device.hid import HIDInterface
    except ImportError:
        return None

    class DualpixHID(HIDInterface):
        def __init__(self):
            super().__init__(
                HID_REPORT_DESCRIPTOR, set_report_buf=bytearray(64), interface_str="dualpix"
            )
            self.link = ReportLink(self.send_report)
            self._out_buf = bytearray(64)
            self._out_ep = None

        def desc_cfg(self, desc, itf_num, ep_num, strs):
            desc.interface(itf_num, 2, 0x03, 0x00, 0x00, len(strs) if self.interface_str else 0)
            if self.interface_str:
                strs.append(self.interface_str)
            self.get_hid_descriptor(desc)
            self._int_ep = ep_num | 0x80
            self._out_ep = ep_num
            desc.endpoint(self._int_ep, "interrupt", 64, 1)
            desc.endpoint(self._out_ep, "interrupt", 64, 1)
            self.idle_rate = 0
            self.protocol = 0

        def num_eps(self):
            return 1

        def on_open(self):
            super().on_open()
            self._receive()

        def _receive(self):
            if self.is_open():
                self.submit_xfer(self._out_ep, self._out_buf, self._received)

        def _received(self, ep, result, count):
            self.link.feed_report(bytes(self._out_buf[:count]))
            self._receive()

        def on_set_report(self, report_data, report_id, report_type):
            self.link.feed_report(bytes(report_data))
            return True

    interface = DualpixHID()
    usb.device.get().init(interface, builtin_driver=True)
    return interface.link


def board_name():
    """INFO's name: ``dualpix`` and the machine, then the words of the optional ``label.txt``
    on the board (e.g. ``rig=left``), which tell boards apart."""
    name = "dualpix " + getattr(sys.implementation, "_machine", "Pico")
    try:
        with open(LABEL_FILE) as handle:
            label = " ".join(handle.read().split())
    except OSError:
        label = ""
    return name + " " + label if label else name


def build(
    link="cdc", sensor="pico", trigger_pin=TRIGGER_PIN, watchdog_ms=WATCHDOG_MS, smps_pwm=None
):
    """The firmware wired to this board: ``link`` "cdc", "hid" or a link object, ``sensor``
    "pico" or "ads1115"; ``watchdog_ms`` 0 leaves the watchdog off (it cannot be stopped once
    started); ``smps_pwm`` None means yes unless the board is a Pico W."""
    if smps_pwm is None:
        smps_pwm = " W" not in getattr(sys.implementation, "_machine", "Pico")
    if smps_pwm:
        machine.Pin(SMPS_MODE_PIN, machine.Pin.OUT, value=1)
    if sensor == "ads1115":
        from dualpix_device.ads1115 import ADS1115

        sda = machine.Pin(I2C_SDA_PIN)
        scl = machine.Pin(I2C_SCL_PIN)
        i2c = machine.I2C(0, sda=sda, scl=scl, freq=I2C_FREQ)
        adc = ADS1115(i2c)
    else:
        adc = PicoADC()
    port = None if isinstance(link, str) else link
    if link == "hid":
        port = hid_link()
        if port is None:
            print("dualpix: no USB HID on this port, using USB CDC")
    if port is None:
        port = cdc_link()
    trigger = PinTrigger(trigger_pin) if trigger_pin is not None else None
    watchdog = machine.WDT(timeout=watchdog_ms) if watchdog_ms else None
    return Firmware(adc, time, trigger, port, watchdog, name=board_name())


def safe_mode(pin=SAFE_PIN):
    """True while the safe-mode pin is held low: the firmware should not start."""
    return machine.Pin(pin, machine.Pin.IN, machine.Pin.PULL_UP).value() == 0


def main(**options):
    """Entry point for main.py: start the command loop unless the board is in safe mode."""
    if safe_mode():
        print(f"dualpix: safe mode (GP{SAFE_PIN} low), firmware not started")
        return None
    build(**options).run()
