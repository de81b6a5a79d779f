#!/bin/sh
# Entrypoint for docker-compose.netem.yml: add a netem qdisc on the container's egress,
# then run the command. NETEM_DELAY (default 150ms) and NETEM_JITTER (default none) are
# tc's own units. tc refuses "distribution" without a jitter ("distribution specified
# but no latency and jitter values"), so the distribution is named only with a jitter.
# If tc fails the service is not started: without its delay it would measure nothing.
set -eu
dev="${NETEM_DEV:-eth0}"
delay="${NETEM_DELAY:-150ms}"
jitter="${NETEM_JITTER:-}"
case "$jitter" in
    "" | 0 | 0ms | 0us | 0s) jitter="" ;;
esac
add_netem() {
    if [ -z "$jitter" ]; then
        tc qdisc add dev "$dev" root netem delay "$delay"
    else
        tc qdisc add dev "$dev" root netem delay "$delay" "$jitter" distribution "${NETEM_DISTRIBUTION:-normal}"
    fi
}
if ! add_netem; then
    echo "netem-entrypoint: tc could not add a netem qdisc (delay $delay${jitter:+ jitter $jitter}) on $dev;" \
        "\"Specified qdisc kind is unknown\" means the host's kernel has no sch_netem" \
        "(try modprobe sch_netem on the host), \"Operation not permitted\" that the" \
        "container lacks NET_ADMIN or does not run as root" >&2
    exit 1
fi
exec "$@"
