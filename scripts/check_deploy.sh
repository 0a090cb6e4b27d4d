#!/usr/bin/env bash
# Validate deploy/*.yaml against the Kubernetes API's own JSON schemas (kubernetes-validate bundles
# them), strictly: an unknown or misspelt field fails. Checked against the oldest Kubernetes the
# manifests need (1.33: backoffLimitPerIndex and podFailurePolicy are GA there) and the newest the
# validator knows. Needs python3; installs the validator into target/deploy-venv.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/deploy-venv
if [ ! -x "$venv/bin/kubernetes-validate" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check kubernetes-validate==1.37.0
fi
for version in 1.33.0 1.37.0; do
  "$venv/bin/kubernetes-validate" --strict --quiet -k "$version" deploy/*.yaml
done
echo "deploy/: $(ls deploy/*.yaml | wc -l) manifests valid for Kubernetes 1.33 and 1.37"
