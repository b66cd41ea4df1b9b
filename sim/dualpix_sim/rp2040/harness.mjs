// An emulated Raspberry Pi Pico for dualpix: the RP2040 of rp2040js running a UF2 image, driven
// by dualpix_sim.emulated_pico over stdin/stdout (see that module for the message format).
//
// What is modelled beyond rp2040js itself, and why:
// - USB CDC OUT reads are held until the host side has bytes: the emulated USB host would
//   otherwise answer every read at once with zero bytes and keep the CPU busy with them;
// - ADC0 (GP26) and an ADS1115 at 0x48 on I2C0 both convert one analog voltage, the simulated
//   photodiode amplifier's output, each with its own reference and resolution;
// - GP22 gets the frame-sync pulses; on a bit-plane screen, a DLP's per-pattern trigger: each
//   plane of a packed frame is a clock alarm in the chip's simulated time, one plane period
//   after the last, that sets the ADC to that plane's voltage and pulses GP22 (the emulator
//   runs slower than real time, so the planes' timing must be the chip's own, not Node's);
// - GP14 is driven high (normal) or low (safe mode), since rp2040js models no pull-ups;
// - the watchdog only calls a hook in rp2040js, at the same instant again and again: the hook
//   stops it, and a fresh chip boots from the same flash, as a real reset would.
import { readFileSync } from 'node:fs';
import { I2CMode, Simulator, USBCDC } from 'rp2040js';

const FLASH_BASE = 0x10000000;
const UF2_BLOCK = 512;
const UF2_MAGIC = [0x0a324655, 0x9e5d5157];
const UF2_NOT_MAIN_FLASH = 0x1;
const WATCHDOG_BASE = 0x40058;
const WATCHDOG_CTRL = 0x00;
const CYCLE_NANOS = 8; // 125 MHz
const SLICE_MS = 4; // run this long between looks at the pipes
const ADC_VREF = 3.3;
const ADC_CODES = 4096;
const ADS_ADDRESS = 0x48;
const ADS_CODES = 32768;
const ADS_RANGES = [6.144, 4.096, 2.048, 1.024, 0.512, 0.256, 0.256, 0.256]; // PGA bits 11:9
const ADS_MUX_AIN0 = 0x4;
const TRIGGER_PIN = 22;
const SAFE_PIN = 14;

const options = JSON.parse(process.argv[2]);
const bootrom = new Uint32Array(new Uint8Array(readFileSync(options.bootrom)).buffer);
const flash = flashFromUF2(readFileSync(options.uf2));
let hangAdcAt = options.hang_adc ?? null; // a fault: this ADC conversion never completes
let adcReads = 0;
let volts = 0;
let chip = null;
let clock = null; // the chip's simulation clock
let resetting = false; // the watchdog fired: boot a fresh chip after this slice
let planesFreeAt = 0; // the chip's nanos when the next packed frame's first plane may start
let outQueue = [];
let heldRead = null;

function flashFromUF2(data) {
  if (data.length === 0 || data.length % UF2_BLOCK) {
    fail(`${options.uf2}: not a UF2 file (its size is not a multiple of 512 bytes)`);
  }
  const image = new Uint8Array(16 * 1024 * 1024).fill(0xff);
  const view = new DataView(data.buffer, data.byteOffset, data.length);
  for (let at = 0; at < data.length; at += UF2_BLOCK) {
    if (view.getUint32(at, true) !== UF2_MAGIC[0] || view.getUint32(at + 4, true) !== UF2_MAGIC[1]) {
      fail(`${options.uf2}: block ${at / UF2_BLOCK} is not a UF2 block`);
    }
    if (view.getUint32(at + 8, true) & UF2_NOT_MAIN_FLASH) continue;
    const address = view.getUint32(at + 12, true) - FLASH_BASE;
    const size = view.getUint32(at + 16, true);
    if (address < 0 || size > 476 || address + size > image.length) {
      fail(`${options.uf2}: block ${at / UF2_BLOCK} lies outside the flash`);
    }
    image.set(data.subarray(at + 32, at + 32 + size), address);
  }
  return image;
}

function fail(message) {
  process.stderr.write(`rp2040 harness: ${message}\n`);
  process.exit(2);
}

// -- messages: type byte, uint32 length (little-endian), payload --------------------------

function send(type, payload = new Uint8Array(0)) {
  const header = Buffer.alloc(5);
  header.write(type, 0, 'latin1');
  header.writeUInt32LE(payload.length, 1);
  process.stdout.write(Buffer.concat([header, Buffer.from(payload)]));
}

let inbox = Buffer.alloc(0);
process.stdin.on('data', (chunk) => {
  inbox = Buffer.concat([inbox, chunk]);
  while (inbox.length >= 5) {
    const size = inbox.readUInt32LE(1);
    if (inbox.length < 5 + size) break;
    receive(String.fromCharCode(inbox[0]), inbox.subarray(5, 5 + size));
    inbox = inbox.subarray(5 + size);
  }
});
process.stdin.on('end', () => process.exit(0));

function receive(type, payload) {
  if (type === 'U') {
    for (const byte of payload) outQueue.push(byte);
    if (heldRead) {
      const { usb, endpoint, size } = heldRead;
      heldRead = null;
      answerRead(usb, endpoint, size);
    }
  } else if (type === 'V') {
    volts = payload.readDoubleLE(0);
    if (chip) setAdc(chip);
  } else if (type === 'T') {
    if (chip) pulse(chip, payload.readUInt32LE(0));
  } else if (type === 'P') {
    if (chip) playPlanes(payload);
  } else if (type === 'Q') {
    process.exit(0);
  }
}

// -- the chip ----------------------------------------------------------------------------

function setAdc(mcu) {
  const code = Math.round((volts / ADC_VREF) * ADC_CODES);
  mcu.adc.channelValues[0] = Math.min(Math.max(code, 0), ADC_CODES - 1);
}

function pulse(mcu, count) {
  for (let i = 0; i < count; i++) {
    mcu.gpio[TRIGGER_PIN].setInputValue(true);
    mcu.gpio[TRIGGER_PIN].setInputValue(false);
  }
}

function playPlanes(payload) {
  // float64 plane period (us), uint32 edges of frames never seen, a float64 voltage per plane.
  // The planes follow those still to play; the unseen frames' edges come at once before them.
  const period = payload.readDoubleLE(0) * 1000;
  const unseen = payload.readUInt32LE(8);
  const planeVolts = [];
  for (let at = 12; at + 8 <= payload.length; at += 8) planeVolts.push(payload.readDoubleLE(at));
  const mcu = chip;
  const at = (nanos, action) => {
    const alarm = clock.createAlarm(() => {
      if (chip === mcu) action(); // a reset since: that chip is gone
    });
    alarm.schedule(Math.max(nanos - clock.nanos, 0));
  };
  let start = Math.max(clock.nanos, planesFreeAt);
  if (unseen) {
    at(start, () => pulse(mcu, unseen));
    start += period;
  }
  planeVolts.forEach((value, plane) => {
    at(start + plane * period, () => {
      volts = value;
      setAdc(mcu);
      pulse(mcu, 1);
    });
  });
  planesFreeAt = start + planeVolts.length * period;
}

function answerRead(usb, endpoint, size) {
  const taken = outQueue.splice(0, size);
  usb.endpointReadDone(endpoint, new Uint8Array(taken));
}

function wireUSB(mcu) {
  const cdc = new USBCDC(mcu.usbCtrl);
  const usb = mcu.usbCtrl;
  const cdcRead = usb.onEndpointRead;
  usb.onEndpointRead = (endpoint, size) => {
    if (endpoint !== cdc.outEndpoint) {
      cdcRead(endpoint, size);
    } else if (outQueue.length) {
      answerRead(usb, endpoint, size);
    } else {
      heldRead = { usb, endpoint, size };
    }
  };
  cdc.onDeviceConnected = () => send('E');
  cdc.onSerialData = (buffer) => send('U', buffer);
}

function wireADS1115(mcu) {
  // Registers: 0 conversion, 1 config; a write sets the pointer, then 16-bit big-endian data.
  const i2c = mcu.i2c[0];
  const registers = [0, 0x8583];
  let pointer = 0;
  let written = [];
  let selected = false;
  let readAt = 0;
  const conversion = () => {
    const config = registers[1];
    if (((config >> 12) & 0x7) !== ADS_MUX_AIN0) return 0; // other inputs are not connected
    const range = ADS_RANGES[(config >> 9) & 0x7];
    const code = Math.round((volts / range) * ADS_CODES);
    return Math.min(Math.max(code, -ADS_CODES), ADS_CODES - 1) & 0xffff;
  };
  i2c.onStart = () => i2c.completeStart();
  i2c.onConnect = (address, mode) => {
    selected = address === ADS_ADDRESS;
    written = [];
    readAt = 0;
    if (selected && mode === I2CMode.Read && pointer === 0) registers[0] = conversion();
    i2c.completeConnect(selected);
  };
  i2c.onWriteByte = (value) => {
    written.push(value);
    if (written.length === 1) pointer = value & 0x3;
    if (written.length === 3 && pointer === 1) registers[1] = (written[1] << 8) | written[2];
    i2c.completeWrite(selected);
  };
  i2c.onReadByte = () => {
    const value = registers[pointer] ?? 0;
    i2c.completeRead(readAt++ % 2 === 0 ? value >> 8 : value & 0xff);
  };
  i2c.onStop = () => i2c.completeStop();
}

function boot() {
  const simulator = new Simulator();
  const mcu = simulator.rp2040;
  mcu.logger = {
    debug() {},
    info() {},
    warn(component, message) {
      process.stderr.write(`[${component}] ${message}\n`);
    },
    error(component, message) {
      process.stderr.write(`[${component}] ${message}\n`);
    },
  };
  mcu.loadBootrom(bootrom);
  mcu.flash.set(flash);
  mcu.core.PC = FLASH_BASE; // boot2 at the start of flash, as the bootrom would jump to it
  mcu.gpio[SAFE_PIN].setInputValue(!options.safe);
  mcu.gpio[TRIGGER_PIN].setInputValue(false);
  setAdc(mcu);
  const adc = mcu.adc;
  const convert = adc.onADCRead;
  adc.onADCRead = (channel) => {
    adcReads += 1;
    if (adcReads === hangAdcAt) {
      hangAdcAt = null; // this conversion never completes: the firmware hangs in it
      return;
    }
    convert(channel);
  };
  wireUSB(mcu);
  wireADS1115(mcu);
  const watchdog = mcu.peripherals[WATCHDOG_BASE];
  watchdog.onWatchdogTrigger = () => {
    watchdog.writeUint32(WATCHDOG_CTRL, 0);
    resetting = true;
  };
  heldRead = null;
  outQueue = [];
  chip = mcu;
  clock = simulator.clock;
  planesFreeAt = 0;
  resetting = false;
}

function run() {
  const core = chip.core;
  const end = performance.now() + SLICE_MS;
  while (!resetting && performance.now() < end) {
    for (let i = 0; i < 20000 && !resetting; i++) {
      if (core.waiting) {
        const nanos = clock.nanosToNextAlarm;
        clock.tick(nanos);
        i += nanos / CYCLE_NANOS;
      } else {
        clock.tick(core.executeInstruction() * CYCLE_NANOS);
      }
    }
  }
  if (resetting) {
    send('R');
    boot();
  }
  setImmediate(run);
}

boot();
run();
