#!/usr/bin/env bash
# Install the SMA pipeline as systemd services: binaries to /usr/local/bin, units to
# /etc/systemd/system, an example config to /etc/sma/rig.toml (kept if present).
# Usage: sudo deploy/install.sh [CONFIG.toml]      then: systemctl start sma.target
set -euo pipefail
cd "$(dirname "$0")/.."
cfg="${1:-config/fish-wave-realtime.toml}"
cargo build --release --workspace
install -d /usr/local/bin /etc/sma /usr/local/share/doc/sma /var/lib/sma
for b in smactl daq-proc ctrl-proc supply-proc logger-proc; do
    install -m 0755 "target/release/$b" /usr/local/bin/
done
if [ ! -e /etc/sma/rig.toml ]; then
    install -m 0644 "$cfg" /etc/sma/rig.toml
    echo "installed $cfg as /etc/sma/rig.toml"
else
    echo "kept the existing /etc/sma/rig.toml"
fi
/usr/local/bin/smactl sim --config /etc/sma/rig.toml --duration 1 >/dev/null || {
    echo "/etc/sma/rig.toml does not validate; fix it before starting the services" >&2
    exit 1
}
install -m 0644 README.md /usr/local/share/doc/sma/
install -m 0644 deploy/systemd/*.service deploy/systemd/*.target /etc/systemd/system/
systemctl daemon-reload
echo "installed; start with: systemctl start sma.target   (journal: journalctl -u 'sma-*' -f)"
