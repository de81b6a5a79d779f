#!/bin/sh
# Entrypoint for docker-compose.netem.yml: add a netem qdisc on the container's egress,
# then run the command. NETEM_DELAY (default 150ms) and NETEM_JITTER (default none) are
# tc's own units. tc refuses "distribution" without a jitter ("distribution specified
# but no latency and jitter values"), so the distribution is named only with a jitter.
set -eu
dev="${NETEM_DEV:-eth0}"
delay="${NETEM_DELAY:-150ms}"
jitter="${NETEM_JITTER:-}"
case "$jitter" in
    "" | 0 | 0ms | 0us | 0s) tc qdisc add dev "$dev" root netem delay "$delay" ;;
    *) tc qdisc add dev "$dev" root netem delay "$delay" "$jitter" distribution "${NETEM_DISTRIBUTION:-normal}" ;;
esac
exec "$@"
