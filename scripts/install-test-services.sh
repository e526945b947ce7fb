#!/usr/bin/env bash
# Installs the real services the tests run against, where missing:
# PostgreSQL's server binaries (each test makes a private cluster with
# initdb and runs it on a free port; nothing is started here) and
# mosquitto (the broker the delivery, depot and scale-out tests start).
# Idempotent; run as root. Debian's packages.
set -euo pipefail

need_apt=()
ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || need_apt+=(postgresql)
command -v psql >/dev/null || need_apt+=(postgresql-client)
[ -x /usr/sbin/mosquitto ] || need_apt+=(mosquitto)
if [ ${#need_apt[@]} -gt 0 ]; then
    if [ "$(id -u)" != 0 ]; then
        echo "test services: missing ${need_apt[*]}; install them as root (apt-get install ${need_apt[*]})" >&2
        exit 1
    fi
    echo "test services: installing ${need_apt[*]}"
    apt-get update -qq
    # No service is started by the packages: the tests run their own.
    made_policy=false
    if [ ! -e /usr/sbin/policy-rc.d ]; then
        printf '#!/bin/sh\nexit 101\n' > /usr/sbin/policy-rc.d
        chmod +x /usr/sbin/policy-rc.d
        made_policy=true
    fi
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
    if $made_policy; then rm -f /usr/sbin/policy-rc.d; fi
fi
