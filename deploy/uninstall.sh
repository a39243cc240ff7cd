#!/usr/bin/env bash
# Stop and remove the SMA services and binaries. /etc/sma and /var/lib/sma are kept.
set -euo pipefail
systemctl stop sma.target 2>/dev/null || true
for u in sma.target sma-daq.service sma-ctrl@.service sma-supply.service sma-logger.service sma-bridge.service; do
    rm -f "/etc/systemd/system/$u"
done
systemctl daemon-reload || true
for b in smactl daq-proc ctrl-proc supply-proc logger-proc bridge-proc; do
    rm -f "/usr/local/bin/$b"
done
rm -rf /usr/local/share/doc/sma /etc/tmpfiles.d/sma.conf /etc/udev/rules.d/60-sma.rules
echo "removed; kept /etc/sma (config), /var/lib/sma (saved models) and the user sma (userdel sma removes it)"
