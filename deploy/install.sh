#!/usr/bin/env bash
# Install the SMA pipeline as systemd services: binaries to /usr/local/bin, units to
# /etc/systemd/system, an example config to /etc/sma/rig.toml (kept if present).
# Usage: sudo deploy/install.sh [CONFIG.toml]      then: systemctl start sma.target
set -euo pipefail
cd "$(dirname "$0")/.."
cfg="${1:-config/fish-wave-realtime.toml}"
cargo build --release --workspace
install -d /usr/local/bin /etc/sma /usr/local/share/doc/sma /var/lib/sma
for b in smactl daq-proc ctrl-proc supply-proc logger-proc bridge-proc; do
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
# the services run as user and group sma; lab users in group sma can run smactl status
getent group sma >/dev/null || groupadd --system sma
getent passwd sma >/dev/null || useradd --system --gid sma --home-dir /var/lib/sma --shell /usr/sbin/nologin sma
chown sma:sma /var/lib/sma
# iceoryx2's root (ipc.root) exists at every boot, writable by sma only
echo "d /tmp/sma-iox2 0770 sma sma -" > /etc/tmpfiles.d/sma.conf
systemd-tmpfiles --create /etc/tmpfiles.d/sma.conf || install -d -o sma -g sma -m 0770 /tmp/sma-iox2
# the PM QoS latency hold and the DAQ board, for group sma
cat > /etc/udev/rules.d/60-sma.rules <<'RULES'
KERNEL=="cpu_dma_latency", GROUP="sma", MODE="0660"
SUBSYSTEM=="comedi", GROUP="sma", MODE="0660"
RULES
udevadm control --reload 2>/dev/null && udevadm trigger 2>/dev/null || true
install -m 0644 deploy/systemd/*.service deploy/systemd/*.target /etc/systemd/system/
systemctl daemon-reload
echo "installed; start with: systemctl start sma.target   (journal: journalctl -u 'sma-*' -f)"
echo "live view (docs/live.md): set pipeline.bridge = true in /etc/sma/rig.toml, then systemctl enable --now sma-bridge"
