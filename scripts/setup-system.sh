#!/usr/bin/env bash
# Debian packages the tests use, installed when missing (CI runs as root on a fresh
# Debian machine):
#   iproute2  `ip netns` and veth: the two-host tests run each host in a network
#             namespace of its own (tests/netns.rs); without it they fall back to
#             loopback and say so.
#   openssl   the certificates of the two-host TLS test.
#   chromium  the browser the UI test drives with Playwright (scripts/ui_browser_test.py;
#             `playwright install` cannot download browsers here).
# Not root, or no apt-get: nothing is installed, and the tests that can fall back do.
set -euo pipefail
need=()
command -v ip > /dev/null || need+=(iproute2)
command -v openssl > /dev/null || need+=(openssl)
[[ -x /usr/bin/chromium ]] || need+=(chromium)
((${#need[@]})) || exit 0
if [[ $(id -u) != 0 ]] || ! command -v apt-get > /dev/null; then
    echo "setup-system: missing ${need[*]}, and cannot install (needs root and apt-get)" >&2
    exit 0
fi
echo "setup-system: installing ${need[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${need[@]}"
