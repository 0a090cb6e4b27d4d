#!/usr/bin/env bash
# Makes the small speech clips that test what the weights-free engine reads from the sound: syllable
# rhythm, vowel height, rounding and frication. Needs espeak-ng and sox; the outputs are committed, so
# CI never runs this.
set -euo pipefail
out="$(dirname "$0")/../crates/emoface/tests/fixtures/phonetic"
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

say() { # name, espeak-ng args...
  local name=$1; shift
  espeak-ng -w "$tmp/$name.wav" "$@"
  # 16 kHz mono 16-bit, 0.3 s of silence either side.
  sox "$tmp/$name.wav" -r 16000 -c 1 -b 16 "$out/$name.wav" pad 0.3 0.3
}

# Five "pa" syllables: the jaw must open five times and the lips close between them.
say papapa -s 140 "pa pa pa pa pa"
# Sustained vowels and a sibilant, written in espeak-ng's phoneme notation ([[...]]).
say aa -s 60 "[[a:a:a:a:]]"
say ii -s 60 "[[i:i:i:i:]]"
# German /u:/ is a back rounded vowel (English espeak-ng fronts it).
say uu -v de -s 60 "[[u:u:u:u:]]"
say ss -s 60 "[[s:s:s:s:]]"
