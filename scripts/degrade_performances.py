#!/usr/bin/env python3
"""Copies of performance data with the audio degraded, for measuring an engine's robustness.

    scripts/degrade_performances.py DATA_DIR OUT_DIR [--kinds noise20,reverb0.7,...]

DATA_DIR holds MANIFEST.csv in the layout of ../shared/realdata. For each kind, OUT_DIR/<kind>/ gets a
MANIFEST.csv, every clip's audio degraded (16-bit WAV, same names) and its curves (copied, or with
their times scaled where the kind changes the tempo), so that

    emoface eval --data OUT_DIR/<kind>

measures the engines on it; the figures compare with those of the clean data, the envelope too (it
is computed on the degraded audio). Kinds:

  noise<dB>     white noise that many dB below the speech level (the RMS of the louder half of the
                samples), as `emoface fit-acoustic` adds it (emoface_train::acoustic::copies)
  reverb<s>     a room of that reverberation time (RT60): the direct sound, then from 5 ms on Gaussian
                noise decaying 60 dB in that time, as loud in all as the direct sound; the fit's
                room model
  rate<Hz>      resampled to that rate (8000: the envelope is not defined there; `eval` shows -)
  phone         a 300-3400 Hz band (4th-order Butterworth) at 8 kHz: a telephone line
  tract<f>      every frequency and the tempo times f (resampled, played at the old rate; the
                curves' times divided by f alike): a shorter (f > 1) or longer vocal tract, a higher
                or lower voice, faster or slower speech

Needs numpy, scipy and soundfile.
"""
import argparse, csv, os, re, shutil, sys
from fractions import Fraction

import numpy as np
import soundfile as sf
from scipy.signal import butter, fftconvolve, resample_poly, sosfilt

DEFAULT_KINDS = "noise30,noise20,reverb0.3,reverb0.7,rate16000,rate8000,phone,tract0.85,tract1.15"


def speech_level(a):
    """The RMS of the louder half of the samples."""
    return np.sqrt(np.mean(a[loud_half(a)] ** 2))


def loud_half(a):
    return np.abs(a) > np.median(np.abs(a))


def white_noise(a, db, rng):
    """`a` with white noise `db` below its speech level."""
    return a + rng.standard_normal(len(a)) * speech_level(a) * 10 ** (-db / 20)


def reverberant(a, rate, rt60, rng):
    """`a` in a room of reverberation time rt60 (see room_response), at `a`'s speech level (over the
    same samples)."""
    wet = fftconvolve(a, room_response(rate, rt60, rng))[: len(a)]
    return wet * speech_level(a) / np.sqrt(np.mean(wet[loud_half(a)] ** 2))


def room_response(rate, rt60, rng):
    """A room's impulse response: the direct sound, then from 5 ms on Gaussian noise decaying 60 dB
    in rt60 seconds (the statistical model of a diffuse reverberant tail), at a direct-to-reverberant
    ratio of 0 dB."""
    n = int(rate * rt60)
    t = np.arange(n) / rate
    tail = rng.standard_normal(n) * 10 ** (-3 * t / rt60)
    tail[: int(0.005 * rate)] = 0.0
    h = tail / np.sqrt((tail ** 2).sum())
    h[0] = 1.0
    return h


def degrade(kind, a, rate, seed):
    """(audio, rate, time scale of the curves) of one clip."""
    rng = np.random.default_rng(seed)
    if kind.startswith("noise"):
        return white_noise(a, float(kind[5:]), rng), rate, 1.0
    if kind.startswith("reverb"):
        return reverberant(a, rate, float(kind[6:]), rng), rate, 1.0
    if kind.startswith("rate"):
        to = int(kind[4:])
        g = np.gcd(to, rate)
        return resample_poly(a, to // g, rate // g), to, 1.0
    if kind == "phone":
        band = sosfilt(butter(4, [300, 3400], btype="band", fs=rate, output="sos"), a)
        g = np.gcd(8000, rate)
        return resample_poly(band, 8000 // g, rate // g), 8000, 1.0
    if kind.startswith("tract"):
        f = Fraction(kind[5:]).limit_denominator(100)
        # f.denominator / f.numerator times as many samples, played at the old rate.
        return resample_poly(a, f.denominator, f.numerator), rate, float(1 / f)
    raise ValueError(f"unknown kind {kind!r}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("data")
    p.add_argument("out")
    p.add_argument("--kinds", default=DEFAULT_KINDS, help=f"comma-separated (default {DEFAULT_KINDS})")
    o = p.parse_args()
    kinds = o.kinds.split(",")
    for kind in kinds:
        if not re.fullmatch(r"(noise|reverb|rate|tract)\d+(\.\d+)?|phone", kind):
            p.error(f"unknown kind {kind!r}: noise<dB>, reverb<s>, rate<Hz>, phone or tract<f>")
    manifest = os.path.join(o.data, "MANIFEST.csv")
    if not os.path.isfile(manifest):
        p.error(f"{manifest}: no such file")
    rows = list(csv.DictReader(open(manifest)))
    for kind in kinds:
        # Written beside the final folder and renamed when whole, so that a failure leaves no
        # half-degraded set to measure.
        final = os.path.join(o.out, kind)
        out = final + ".partial"
        shutil.rmtree(out, ignore_errors=True)
        for i, r in enumerate(rows):
            a, rate = sf.read(os.path.join(o.data, r["audio"]), always_2d=True)
            b, to, scale = degrade(kind, a.mean(1), rate, i)
            peak = np.abs(b).max()
            audio = os.path.join(out, r["audio"])
            os.makedirs(os.path.dirname(audio), exist_ok=True)
            sf.write(audio, b * min(1.0, 0.99 / peak) if peak > 0 else b, to, subtype="PCM_16")
            curves = os.path.join(out, r["curves"])
            os.makedirs(os.path.dirname(curves), exist_ok=True)
            if scale == 1.0:
                shutil.copyfile(os.path.join(o.data, r["curves"]), curves)
                continue
            with open(os.path.join(o.data, r["curves"]), newline="") as src, open(curves, "w", newline="") as dst:
                reader = csv.DictReader(src)
                writer = csv.DictWriter(dst, fieldnames=reader.fieldnames)
                writer.writeheader()
                for x in reader:
                    writer.writerow({**x, "time": repr(float(x["time"]) * scale)})
        with open(os.path.join(out, "MANIFEST.csv"), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=rows[0].keys())
            w.writeheader()
            for r in rows:
                if "seconds" in r and kind.startswith("tract"):
                    r = {**r, "seconds": f"{float(r['seconds']) / float(kind[5:]):.3f}"}
                w.writerow(r)
        shutil.rmtree(final, ignore_errors=True)
        os.replace(out, final)
        print("wrote", final)


if __name__ == "__main__":
    sys.exit(main())
