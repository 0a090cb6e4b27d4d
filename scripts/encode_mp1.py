#!/usr/bin/env python3
"""A minimal MPEG-1 Layer I (MP1) encoder, for the test fixtures only (ffmpeg has no MP1 encoder).

Usage: encode_mp1.py IN.wav OUT.mp1 KBPS

IN must be mono 16-bit PCM at 32, 44.1 or 48 kHz. The encoder follows ISO/IEC 11172-3: the polyphase
analysis filterbank of Annex C.1.3 with the analysis window C[i] = D[i] / 32 (D is the synthesis window
of Table B.3), one scalefactor per subband and frame, and Layer I quantisation (2^nb - 1 levels,
most significant bit inverted). There is no psychoacoustic model: bits go, one at a time, to the
subband whose quantisation noise is largest, which maximises the waveform SNR. Mono, no CRC.
"""
import sys
import wave

import numpy as np

# ISO/IEC 11172-3 Table B.3, D[0..256] in units of 2^-16 (the same integers as ffmpeg's
# ff_mpa_enwindow). The rest follows from D[512 - i] = -D[i], except that the entries at multiples
# of 64 keep their sign.
D_HALF = [
    0, -1, -1, -1, -1, -1, -1, -2, -2, -2, -2, -3, -3, -4, -4, -5, -5, -6, -7, -7, -8, -9, -10, -11,
    -13, -14, -16, -17, -19, -21, -24, -26, -29, -31, -35, -38, -41, -45, -49, -53, -58, -63, -68, -73,
    -79, -85, -91, -97, -104, -111, -117, -125, -132, -139, -147, -154, -161, -169, -176, -183, -190,
    -196, -202, -208, 213, 218, 222, 225, 227, 228, 228, 227, 224, 221, 215, 208, 200, 189, 177, 163,
    146, 127, 106, 83, 57, 29, -2, -36, -72, -111, -153, -197, -244, -294, -347, -401, -459, -519,
    -581, -645, -711, -779, -848, -919, -991, -1064, -1137, -1210, -1283, -1356, -1428, -1498, -1567,
    -1634, -1698, -1759, -1817, -1870, -1919, -1962, -2001, -2032, -2057, -2075, -2085, -2087, -2080,
    -2063, 2037, 2000, 1952, 1893, 1822, 1739, 1644, 1535, 1414, 1280, 1131, 970, 794, 605, 402, 185,
    -45, -288, -545, -814, -1095, -1388, -1692, -2006, -2330, -2663, -3004, -3351, -3705, -4063, -4425,
    -4788, -5153, -5517, -5879, -6237, -6589, -6935, -7271, -7597, -7910, -8209, -8491, -8755, -8998,
    -9219, -9416, -9585, -9727, -9838, -9916, -9959, -9966, -9935, -9863, -9750, -9592, -9389, -9139,
    -8840, -8492, -8092, -7640, -7134, 6574, 5959, 5288, 4561, 3776, 2935, 2037, 1082, 70, -998, -2122,
    -3300, -4533, -5818, -7154, -8540, -9975, -11455, -12980, -14548, -16155, -17799, -19478, -21189,
    -22929, -24694, -26482, -28289, -30112, -31947, -33791, -35640, -37489, -39336, -41176, -43006,
    -44821, -46617, -48390, -50137, -51853, -53534, -55178, -56778, -58333, -59838, -61289, -62684,
    -64019, -65290, -66494, -67629, -68692, -69679, -70590, -71420, -72169, -72835, -73415, -73908,
    -74313, -74630, -74856, -74992, 75038
]

RATES = {44100: 0, 48000: 1, 32000: 2}
# Layer I bit rates (kb/s) by bitrate_index.
KBPS = [None, 32, 64, 96, 128, 160, 192, 224, 256, 288, 320, 352, 384, 416, 448]


def synthesis_window():
    d = np.zeros(512)
    d[:257] = D_HALF
    for i in range(257, 512):
        d[i] = d[512 - i] if (512 - i) % 64 == 0 else -d[512 - i]
    return d / 65536.0


def analysis(x):
    """Subband samples S[block, subband] for each block of 32 input samples (Annex C.1.3)."""
    c = synthesis_window() / 32.0
    k = np.arange(32)[:, None]
    i = np.arange(64)[None, :]
    m = np.cos((2 * k + 1) * (i - 16) * np.pi / 64)
    padded = np.concatenate([np.zeros(480), x])
    blocks = len(x) // 32
    out = np.empty((blocks, 32))
    for t in range(blocks):
        # X[0] is the newest sample: the 512 most recent samples, reversed.
        window = padded[t * 32 : t * 32 + 512][::-1]
        z = c * window
        y = z.reshape(8, 64).sum(axis=0)
        out[t] = m @ y
    return out


class Bits:
    def __init__(self):
        self.bits = []

    def put(self, value, n):
        self.bits.extend((value >> (n - 1 - b)) & 1 for b in range(n))

    def bytes(self, length):
        assert len(self.bits) <= 8 * length, (len(self.bits), length)
        bits = self.bits + [0] * (8 * length - len(self.bits))
        return bytes(int("".join(map(str, bits[b : b + 8])), 2) for b in range(0, len(bits), 8))


def encode(x, rate, kbps):
    frame_bytes = 12 * kbps * 1000 // rate * 4
    assert 12 * kbps * 1000 % rate == 0, "a rate and bit rate that need padding slots"
    scalefactors = 2.0 ** (1 - np.arange(63) / 3)
    x = np.concatenate([x, np.zeros(-len(x) % 384)])
    subbands = analysis(x)
    out = bytearray()
    for f in range(len(x) // 384):
        s = subbands[f * 12 : (f + 1) * 12]  # 12 samples x 32 subbands
        peak = np.abs(s).max(axis=0)
        # The smallest scalefactor that is still >= the peak.
        sf_index = np.array([max([i for i in range(63) if scalefactors[i] >= p] or [0]) for p in peak])
        sf = scalefactors[sf_index]
        power = (s ** 2).mean(axis=0)
        nb = np.zeros(32, dtype=int)
        budget = 8 * frame_bytes - 32 - 4 * 32

        def noise(sb):
            if nb[sb] == 0:
                return power[sb]
            step = 2 * sf[sb] / (2 ** nb[sb] - 1)
            return step ** 2 / 12

        while True:
            best, best_noise = None, 0.0
            for sb in range(32):
                cost = 6 + 24 if nb[sb] == 0 else 12
                if nb[sb] < 15 and cost <= budget and noise(sb) > best_noise:
                    best, best_noise = sb, noise(sb)
            if best is None or best_noise <= 0:
                break
            budget -= 6 + 24 if nb[best] == 0 else 12
            nb[best] = 2 if nb[best] == 0 else nb[best] + 1
        bits = Bits()
        # Header: sync, MPEG-1, Layer I, no CRC, bit rate, sampling rate, no padding, mono.
        bits.put(0xFFF, 12)
        bits.put(1, 1)
        bits.put(3, 2)
        bits.put(1, 1)
        bits.put(KBPS.index(kbps), 4)
        bits.put(RATES[rate], 2)
        bits.put(0, 2)
        bits.put(3, 2)
        bits.put(0, 6)
        for sb in range(32):
            bits.put(nb[sb] - 1 if nb[sb] else 0, 4)
        for sb in range(32):
            if nb[sb]:
                bits.put(int(sf_index[sb]), 6)
        for t in range(12):
            for sb in range(32):
                n = nb[sb]
                if not n:
                    continue
                top = 2 ** (n - 1) - 1
                level = int(np.clip(np.rint(s[t, sb] / sf[sb] * (2 ** n - 1) / 2), -top, top))
                code = ((level - 1) & (2 ** n - 1)) ^ (1 << (n - 1))
                bits.put(code, n)
        out += bits.bytes(frame_bytes)
    return bytes(out)


def main():
    src, dst, kbps = sys.argv[1], sys.argv[2], int(sys.argv[3])
    with wave.open(src, "rb") as w:
        assert w.getnchannels() == 1 and w.getsampwidth() == 2, "mono 16-bit PCM only"
        rate = w.getframerate()
        x = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2") / 32768.0
    with open(dst, "wb") as f:
        f.write(encode(x, rate, kbps))


if __name__ == "__main__":
    main()
