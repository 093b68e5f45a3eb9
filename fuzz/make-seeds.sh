#!/usr/bin/env bash
# Regenerates the fuzz targets' seed corpora under fuzz/seeds/ from the formats of this build:
# real request/reply frames for the frame decoder and both controller targets, and real weight
# and surrogate blobs for the blob parser (the committed firmware model, a seeded network of
# each feature variant exported by `sapo export`, and, when the data set is present, the two
# trained agents exported for the real plant). Run it after any format change (blob version,
# features code, message fields) and commit fuzz/seeds/.
#
#   fuzz/make-seeds.sh            # data set from $SAPO_DATA, default ../shared/data/lutz2024
set -euo pipefail
cd "$(dirname "$0")/.."
data="${SAPO_DATA:-$(cd .. && pwd)/shared/data/lutz2024}"
blobs="$(mktemp -d)"
trap 'rm -rf "$blobs"' EXIT
cargo build --release -p sapo
sapo=target/release/sapo
"$sapo" export --seeded 2 --features paper --hidden 16 --out "$blobs/seeded-paper.bin" \
  --surrogate-out "$blobs/builtin-surrogate.bin" --calib-states 50 >/dev/null
"$sapo" export --seeded 3 --features delta --hidden 16 --out "$blobs/seeded-delta.bin" \
  --calib-states 50 >/dev/null
if [ -d "$data/fea" ]; then
  for m in m5 m10; do
    "$sapo" export --data "$data" --agent "models/sapo-rl-$m.safetensors" \
      --out "$blobs/real-$m.bin" --surrogate-out "$blobs/real-surrogate.bin" >/dev/null
  done
else
  echo "notice: no data set at $data; the real agents' blobs are not among the seeds"
fi
rm -rf fuzz/seeds
SAPO_FUZZ_BLOBS="$blobs" cargo test --release -p sapo --test fuzz_seeds -- --ignored
ls -R fuzz/seeds | head -50
