#!/usr/bin/env bash
# Regenerates crates/emoface/tests/fixtures/formats/: the committed speech sentence
# (fixtures/speech/speech_{16k,48k}.wav) in every container and codec the decoder reads, as phones,
# cameras, recorders and DAWs write them, plus reference numbers from ffmpeg's own decoders.
# The outputs are committed; CI never runs this. Needs ffmpeg (Debian's: apt-get install -y ffmpeg)
# and python3 with numpy. Run from anywhere: scripts/make_format_fixtures.sh
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
SPEECH=$ROOT/crates/emoface/tests/fixtures/speech
OUT=$ROOT/crates/emoface/tests/fixtures/formats
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$OUT"
rm -f "$OUT"/*.{aiff,aifc,caf,m4a,mov,mp4,mkv,webm,opus,mp1,mp2,mka,json}

S16=$SPEECH/speech_16k.wav
S48=$SPEECH/speech_48k.wav
# -bitexact: no encoder-version tags or random ids, so reruns give the same files.
FF=(ffmpeg -hide_banner -loglevel error -y)
BITEXACT=(-fflags +bitexact -flags:a +bitexact -flags:v +bitexact)
# A 16x16 black picture at 10 fps for as long as the sentence: the video track of a take or a call.
VIDEO=(-f lavfi -i "color=black:size=16x16:rate=10:duration=4.635")
X264=(-c:v libx264 -preset veryslow -crf 51 -pix_fmt yuv420p)
# ffmpeg's AAC encoder fills some bands with noise (PNS) by default; two decoders draw different
# noise there, so it is off: the tests compare waveforms. Apple's encoders do not use PNS either.
AAC=(-c:a aac -b:a 48k -aac_pns 0)

# ---- lossless, at 16 kHz: decodes bit-exact to speech_16k.wav ---------------------------------------
"${FF[@]}" -i "$S16" "${BITEXACT[@]}" -c:a pcm_s16be "$OUT/speech_16k.aiff"
# AIFF-C with little-endian samples ('sowt'), as Logic and GarageBand bounce.
"${FF[@]}" -i "$S16" "${BITEXACT[@]}" -c:a pcm_s16le -f aiff "$OUT/speech_16k_sowt.aifc"
"${FF[@]}" -i "$S16" "${BITEXACT[@]}" -c:a alac "$OUT/speech_16k_alac.m4a"
"${FF[@]}" -i "$S16" "${BITEXACT[@]}" -c:a alac "$OUT/speech_16k_alac.caf"

# ---- lossy, at 48 kHz from speech_48k.wav ------------------------------------------------------------
# A phone's voice memo: AAC-LC in M4A.
"${FF[@]}" -i "$S48" "${BITEXACT[@]}" "${AAC[@]}" "$OUT/speech_48k_aac.m4a"
# A Live Link Face take: QuickTime, H.264 video first, AAC audio second.
"${FF[@]}" "${VIDEO[@]}" -i "$S48" "${BITEXACT[@]}" -map 0:v -map 1:a "${X264[@]}" \
    "${AAC[@]}" "$OUT/speech_48k_aac_video.mov"
# A Zoom recording: MP4 with the index first (faststart), H.264 + AAC.
"${FF[@]}" "${VIDEO[@]}" -i "$S48" "${BITEXACT[@]}" -map 0:v -map 1:a "${X264[@]}" \
    "${AAC[@]}" -movflags +faststart "$OUT/speech_48k_aac_video.mp4"
# An OBS recording: Matroska, H.264 + AAC.
"${FF[@]}" "${VIDEO[@]}" -i "$S48" "${BITEXACT[@]}" -map 0:v -map 1:a "${X264[@]}" \
    "${AAC[@]}" "$OUT/speech_48k_aac_video.mkv"
# A browser recording (MediaRecorder): WebM, VP8 + Opus.
"${FF[@]}" "${VIDEO[@]}" -i "$S48" "${BITEXACT[@]}" -map 0:v -map 1:a -c:v libvpx -b:v 20k \
    -c:a libopus -b:a 32k "$OUT/speech_48k_opus_video.webm"
# Voice chat: Ogg Opus at a speech bit rate.
"${FF[@]}" -i "$S48" "${BITEXACT[@]}" -c:a libopus -b:a 24k "$OUT/speech_48k.opus"
# Broadcast audio: MPEG-1 Layer II.
"${FF[@]}" -i "$S48" "${BITEXACT[@]}" -c:a mp2 -b:a 96k "$OUT/speech_48k.mp2"
# MPEG-1 Layer I: ffmpeg has no encoder, so the project's own (scripts/encode_mp1.py).
python3 "$ROOT/scripts/encode_mp1.py" "$S48" "$OUT/speech_48k.mp1" 96

# ---- what must be refused ----------------------------------------------------------------------------
# Video only: no audio track to animate.
"${FF[@]}" "${VIDEO[@]}" "${BITEXACT[@]}" -t 0.5 "${X264[@]}" "$OUT/video_only.mp4"
"${FF[@]}" "${VIDEO[@]}" "${BITEXACT[@]}" -t 0.5 -c:v libvpx -b:v 20k "$OUT/video_only.webm"
# A codec no decoder here reads (AC-3, as DVDs and some cameras write): refused, naming the codec.
"${FF[@]}" -f lavfi -i "sine=frequency=440:duration=0.3:sample_rate=48000" "${BITEXACT[@]}" \
    -c:a ac3 -b:a 64k "$OUT/tone_ac3.mka"

# ---- what ffmpeg's own decoders give -----------------------------------------------------------------
# For each fixture: the samples ffmpeg decodes (after what it cuts of the container's delay and
# padding) and, with both it and its source WAV brought to 16 kHz by ffmpeg's resampler, the lag of
# best alignment and the SNR there. The tests hold emoface's decoder to the same numbers. Opus goes
# through libopus, the reference decoder (ffmpeg's own Opus decoder is 1-2 samples off it).
for f in "$OUT"/speech_*; do
    name=$(basename "$f")
    case $name in
        speech_16k*) src=$S16 ;;
        *) src=$S48 ;;
    esac
    decoder=()
    case $name in *opus*) decoder=(-c:a libopus) ;; esac
    "${FF[@]}" "${decoder[@]}" -i "$f" -map 0:a:0 -f f32le -ac 1 "$TMP/$name.native.f32"
    "${FF[@]}" "${decoder[@]}" -i "$f" -map 0:a:0 -f f32le -ac 1 -ar 16000 "$TMP/$name.16k.f32"
    rate=$(ffprobe -v error -select_streams a:0 -show_entries stream=sample_rate -of csv=p=0 "$f")
    echo "$name $(basename "$src") $rate"
done >"$TMP/list"
"${FF[@]}" -i "$S48" -f f32le -ac 1 -ar 16000 "$TMP/speech_48k.wav.16k.f32"
"${FF[@]}" -i "$S16" -f f32le -ac 1 "$TMP/speech_16k.wav.16k.f32"

python3 - "$TMP" "$OUT/ffmpeg_reference.json" <<'PY'
import json
import sys
from pathlib import Path

import numpy as np

tmp, out = Path(sys.argv[1]), Path(sys.argv[2])


def best_alignment(x, y, max_lag=2000, edge=200):
    """(lag, SNR dB) maximising the SNR of y against x, y[i + lag] ~ x[i], 200 samples off the ends."""
    n = len(x) - 2 * edge - 2 * max_lag
    best = None
    for lag in range(-max_lag, max_lag + 1):
        a = x[edge + max_lag : edge + max_lag + n]
        b = y[edge + max_lag + lag : edge + max_lag + lag + n]
        if len(b) < n:
            continue
        err = np.sum((a - b) ** 2)
        snr = np.inf if err == 0 else 10 * np.log10(np.sum(a**2) / err)
        if best is None or snr > best[1]:
            best = (lag, snr)
    return best


reference = {}
for line in (tmp / "list").read_text().split("\n"):
    if not line:
        continue
    name, source, rate = line.split()
    native = np.fromfile(tmp / f"{name}.native.f32", dtype="<f4")
    y = np.fromfile(tmp / f"{name}.16k.f32", dtype="<f4").astype(np.float64)
    x = np.fromfile(tmp / f"{source}.16k.f32", dtype="<f4").astype(np.float64)
    lag, snr = best_alignment(x, y)
    reference[name] = {
        "source": source,
        "rate": int(rate),
        "samples": len(native),
        "lag_16k": lag,
        "snr_db": None if np.isinf(snr) else round(float(snr), 2),
    }
    print(f"{name:32} {len(native):7} samples at {rate} Hz, lag {lag:4}, SNR {snr:6.2f} dB")
out.write_text(json.dumps(reference, indent=1) + "\n")
PY

du -ch "$OUT"/* | tail -n 1
