#!/bin/bash
# Install a single-node SLURM (slurmctld, slurmd, client tools) and munge, for the
# SLURM backend's integration tests (tests/slurm_cluster.py starts its own daemons
# with a private configuration). Idempotent: does nothing when everything is there.
# Debian/Ubuntu, as root; `make system-deps` runs it.
set -euo pipefail

need=()
for tool in slurmctld slurmd sbatch squeue scancel munged; do
    command -v "$tool" >/dev/null 2>&1 || need+=("$tool")
done
if [ ${#need[@]} -eq 0 ] && [ -e /etc/munge/munge.key ]; then
    exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "install-slurm.sh: missing ${need[*]:-/etc/munge/munge.key}; run as root to install slurm" >&2
    exit 1
fi

# Do not let the packages start the system daemons: the tests start their own, on their own
# ports and sockets, and a stray slurmctld with the packaged config would only get in the way.
policy=/usr/sbin/policy-rc.d
saved=""
if [ -e "$policy" ]; then
    saved=$(mktemp)
    cp -p "$policy" "$saved"
fi
restore() {
    if [ -n "$saved" ]; then mv -f "$saved" "$policy"; else rm -f "$policy"; fi
}
trap restore EXIT
printf '#!/bin/sh\nexit 101\n' > "$policy"
chmod 755 "$policy"

export DEBIAN_FRONTEND=noninteractive
apt-get update -q
apt-get install -y -q --no-install-recommends slurmctld slurmd slurm-client munge

if [ ! -e /etc/munge/munge.key ]; then
    if command -v mungekey >/dev/null 2>&1; then
        mungekey --create --keyfile=/etc/munge/munge.key
    else
        dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key 2>/dev/null
    fi
    chown munge:munge /etc/munge/munge.key 2>/dev/null || true
    chmod 400 /etc/munge/munge.key
fi
