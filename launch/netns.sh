#!/usr/bin/env bash
# Two network namespaces joined by a veth pair: two "hosts" on one machine that share
# no address (each sees only its own 10.x address and loopback). Needs root.
#
#   launch/netns.sh up TAG        create pdc-TAG-a (10.77.0.1) and pdc-TAG-b (10.77.0.2)
#   launch/netns.sh bytes TAG     print "rx_bytes tx_bytes" of host a's veth (the wire)
#   launch/netns.sh down TAG      remove both (and the veth pair with them)
#
# Run a host's share inside its namespace with `ip netns exec pdc-TAG-a launch/deploy.sh
# ... --host a`. (`tc netem` would add delay and loss here, but this kernel has no
# sch_netem; launch/linkdelay.py delays a link in user space instead.)
set -euo pipefail
cmd=${1:?usage: launch/netns.sh up|bytes|down TAG}
tag=${2:?usage: launch/netns.sh up|bytes|down TAG}
a=pdc-$tag-a
b=pdc-$tag-b
# veth names are at most 15 characters
va=va$tag
vb=vb$tag
case $cmd in
up)
    ip netns add "$a"
    ip netns add "$b"
    ip link add "${va:0:15}" type veth peer name "${vb:0:15}"
    ip link set "${va:0:15}" netns "$a"
    ip link set "${vb:0:15}" netns "$b"
    ip -n "$a" addr add 10.77.0.1/24 dev "${va:0:15}"
    ip -n "$b" addr add 10.77.0.2/24 dev "${vb:0:15}"
    for ns in "$a" "$b"; do ip -n "$ns" link set lo up; done
    ip -n "$a" link set "${va:0:15}" up
    ip -n "$b" link set "${vb:0:15}" up
    ;;
bytes)
    ip netns exec "$a" cat "/sys/class/net/${va:0:15}/statistics/rx_bytes" "/sys/class/net/${va:0:15}/statistics/tx_bytes" | tr '\n' ' '
    echo
    ;;
down)
    ip netns del "$a" 2>/dev/null || true
    ip netns del "$b" 2>/dev/null || true
    ;;
*)
    echo "usage: launch/netns.sh up|bytes|down TAG" >&2
    exit 2
    ;;
esac
