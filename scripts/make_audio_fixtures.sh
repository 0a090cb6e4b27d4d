#!/usr/bin/env bash
# Regenerates the audio fixtures under crates/emoface/tests/fixtures/{speech,audio}.
# The outputs are committed; CI never runs this. Needs espeak-ng, sox, ffmpeg and python3 with numpy.
# Run from anywhere: scripts/make_audio_fixtures.sh
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
SPEECH=$ROOT/crates/emoface/tests/fixtures/speech
AUDIO=$ROOT/crates/emoface/tests/fixtures/audio
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$SPEECH" "$AUDIO"

EN_TEXT="The quick brown fox jumps over the lazy dog, and then it rests in the warm sun."
DE_TEXT="Guten Morgen, wie geht es dir heute?"

# -D everywhere: no dither, so reruns give byte-identical files.
# ffmpeg -bitexact: no encoder-version tags, same reason.
FF=(ffmpeg -hide_banner -loglevel error -y)
BITEXACT=(-fflags +bitexact -flags:a +bitexact)

# espeak-ng pads its output unevenly; cut its own silence so that ours is exactly 0.4 s each side.
trim_silence() {
    sox "$1" "$2" silence 1 0.01 0.1% reverse silence 1 0.01 0.1% reverse
}

# ---- speech ---------------------------------------------------------------------------------------
espeak-ng -v en-us -s 210 -w "$TMP/en.wav" "$EN_TEXT"
trim_silence "$TMP/en.wav" "$TMP/en_trim.wav"
# All three rates come from the same 22.05 kHz synthesis, so they are the same signal in time.
for pair in 16000:16k 44100:44k 48000:48k; do
    rate=${pair%%:*}
    name=${pair##*:}
    sox -D "$TMP/en_trim.wav" -b 16 -e signed-integer "$SPEECH/speech_$name.wav" pad 0.4 0.4 rate -v "$rate"
done

espeak-ng -v de -w "$TMP/de.wav" "$DE_TEXT"
trim_silence "$TMP/de.wav" "$TMP/de_trim.wav"
sox -D "$TMP/de_trim.wav" -b 16 -e signed-integer "$SPEECH/speech_de_16k.wav" pad 0.4 0.4 rate -v 16000

# ---- tones: 0.5 s of 440 Hz at amplitude 0.5 -------------------------------------------------------
tone() { # tone OUT RATE SOX_FORMAT_ARGS...
    local out=$1 rate=$2
    shift 2
    sox -D -n -r "$rate" -c 1 "$@" "$AUDIO/$out" synth 0.5 sine 440 vol 0.5
}
tone tone_u8_44k.wav 44100 -b 8 -e unsigned-integer
tone tone_s16_44k.wav 44100 -b 16 -e signed-integer
tone tone_s24_44k.wav 44100 -b 24 -e signed-integer
tone tone_s32_44k.wav 44100 -b 32 -e signed-integer
tone tone_f32_44k.wav 44100 -b 32 -e floating-point
tone tone_s16_16k.wav 16000 -b 16 -e signed-integer
# Stereo with different content per channel (left 440 Hz at 0.5, right 660 Hz at 0.3), at 16 kHz so
# the mixdown can be checked exactly, with no resampler in between.
sox -D -n -r 16000 -c 2 -b 16 -e signed-integer "$AUDIO/tone_stereo_s16_16k.wav" \
    synth 0.5 sine 440 sine 660 remix 1v0.5 2v0.3

tone tone_f32_master.wav 44100 -b 32 -e floating-point
mv "$AUDIO/tone_f32_master.wav" "$TMP/master.wav"
"${FF[@]}" -i "$TMP/master.wav" "${BITEXACT[@]}" -c:a flac -sample_fmt s16 "$AUDIO/tone_44k.flac"
"${FF[@]}" -i "$TMP/master.wav" "${BITEXACT[@]}" -c:a libmp3lame -b:a 96k "$AUDIO/tone_44k.mp3"
"${FF[@]}" -i "$TMP/master.wav" "${BITEXACT[@]}" -c:a libvorbis -q:a 3 "$AUDIO/tone_44k.ogg"
"${FF[@]}" -i "$TMP/master.wav" "${BITEXACT[@]}" -c:a adpcm_ms "$AUDIO/tone_adpcm_ms_44k.wav"
# Video first, then the tone: the decoder must pick the audio track.
"${FF[@]}" -f lavfi -i "color=black:size=16x16:duration=0.5:rate=10" -i "$TMP/master.wav" \
    "${BITEXACT[@]}" -map 0:v -map 1:a -c:v libtheora -c:a libvorbis -q:a 3 "$AUDIO/tone_with_video_44k.ogg"

# ---- inputs that must be refused (or, for truncated data, decoded as far as it goes) ---------------
# Ogg Opus (ffmpeg's sine: amplitude 1/8), and an Ogg file with video only.
"${FF[@]}" -f lavfi -i "sine=frequency=440:duration=0.5:sample_rate=48000" "${BITEXACT[@]}" \
    -c:a libopus -b:a 24k "$AUDIO/tone_48k.opus"
"${FF[@]}" -f lavfi -i "color=black:size=16x16:duration=0.2:rate=10" "${BITEXACT[@]}" \
    -c:v libtheora "$AUDIO/video_only.ogg"

: >"$AUDIO/empty.wav"

python3 - "$AUDIO" <<'PY'
import math
import random
import struct
import sys
from pathlib import Path

out = Path(sys.argv[1])

def wav(fmt_tag, channels, rate, bits, data, data_size=None, riff_size=None):
    """A canonical 44-byte-header WAV; the size fields can be made to lie."""
    block = channels * bits // 8
    data_size = len(data) if data_size is None else data_size
    riff_size = 36 + data_size if riff_size is None else riff_size
    fmt = struct.pack("<HHIIHH", fmt_tag, channels, rate, rate * block, block, bits)
    return (b"RIFF" + struct.pack("<I", riff_size) + b"WAVE"
            + b"fmt " + struct.pack("<I", len(fmt)) + fmt
            + b"data" + struct.pack("<I", data_size) + data)

def tone_s16(n, rate=16000):
    return b"".join(struct.pack("<h", round(16384 * math.sin(2 * math.pi * 440 * i / rate)))
                    for i in range(n))

# Random bytes: fixed seed, so reruns are identical.
(out / "random.bin").write_bytes(random.Random(20261214).randbytes(4096))

# Half the data gone, cut in the middle of a sample; the header still claims all 8000 samples.
full = tone_s16(8000)
(out / "truncated.wav").write_bytes(wav(1, 1, 16000, 16, full)[: 44 + len(full) // 2 + 1])

# The file ends inside the fmt chunk.
(out / "truncated_header.wav").write_bytes(wav(1, 1, 16000, 16, full)[:30])

# 0.25 s of data, but the data chunk (and RIFF) size fields claim 1 MB more.
quarter = tone_s16(4000)
(out / "lying_header.wav").write_bytes(wav(1, 1, 16000, 16, quarter, data_size=len(quarter) + 1_000_000))

# A header that claims zero channels.
(out / "zero_channels.wav").write_bytes(wav(1, 0, 16000, 16, quarter))

# 32-bit float with a NaN at sample 4000 (0.25 s) and +inf at sample 6000.
samples = [0.5 * math.sin(2 * math.pi * 440 * i / 16000) for i in range(8000)]
samples[4000] = float("nan")
samples[6000] = float("inf")
(out / "nan.wav").write_bytes(wav(3, 1, 16000, 32, struct.pack(f"<{len(samples)}f", *samples)))

# 100 samples at 16 kHz: less than one 60 fps frame (267 samples).
(out / "too_short.wav").write_bytes(wav(1, 1, 16000, 16, tone_s16(100)))
PY

# ---- reference values for normalise(), from numpy in float64 ---------------------------------------
python3 - "$SPEECH/speech_16k.wav" "$SPEECH/speech_16k.normalise.json" <<'PY'
import json
import sys
import wave

import numpy as np

with wave.open(sys.argv[1], "rb") as w:
    assert w.getsampwidth() == 2 and w.getnchannels() == 1 and w.getframerate() == 16000
    x = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2").astype(np.float64) / 32768.0
# wav2vec 2.0 feature extractor, do_normalize: population variance, epsilon 1e-7.
y = (x - x.mean()) / np.sqrt(x.var() + 1e-7)
idx = [0, 1, 100, 6400, 16000, 24000, 32000, 40000, len(x) // 2, len(x) - 1]
json.dump({
    "samples": len(x),
    "mean": x.mean(),
    "var": x.var(),
    "indices": idx,
    "values": [float(y[i]) for i in idx],
}, open(sys.argv[2], "w"), indent=1)
PY

du -ch "$SPEECH"/* "$AUDIO"/* | tail -n 1
