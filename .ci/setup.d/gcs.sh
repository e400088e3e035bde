#!/usr/bin/env bash
# cairn-gcs test dependencies: pgmpy for the Bayesian-network cross-check (gcs/tests/pgmpy.rs).
# Sourced by .ci/setup after it creates the venv at "$CAIRN_VENV". Idempotent and pinned.
set -euo pipefail

: "${CAIRN_VENV:=target/venv}"
: "${CAIRN_MODELS:=target/models}"

# pgmpy 1.1.2 needs no torch; its dependencies are pinned to the versions tested.
if ci_planning || ! "$CAIRN_VENV/bin/python" -c 'import pgmpy, sys; sys.exit(pgmpy.__version__ != "1.1.2")' 2>/dev/null; then
    ci_pip "gcs.sh: pgmpy cross-check" \
        pgmpy==1.1.2 numpy==2.4.6 scipy==1.17.1 pandas==3.1.2 networkx==3.6.1 \
        scikit-learn==1.9.1 statsmodels==0.15.0 opt_einsum==3.4.0 pyparsing==3.3.3 \
        joblib==1.6.0 tqdm==4.70.1 scikit-base==1.2.0
fi

# Debian's mosquitto: the broker of the deployed topology (`cairn mission --processes`,
# tests/tests/processes.rs). The tests start it on their own port; the package's service is
# not used.
ci_apt_need "gcs.sh: MQTT broker for the separate-process mission test" mosquitto

# libfaketime: the fault campaign's GCS clock jumps (`cairn bench faults --cases
# gcs-clock-forward-10s,gcs-clock-back-10s`) shift one process's wall clock with it.
ci_apt_need "gcs.sh: wall-clock jumps for the fault campaign" libfaketime
