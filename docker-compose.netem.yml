# A variant for hosts whose kernel has the netem qdisc: real `tc netem` instead of the
# user-space proxy. The camera's egress (frames) and the server's egress (commands) each
# get half the loop delay:
#   ISPACE_TOKEN=... NETEM_DELAY=300ms NETEM_JITTER=20ms \
#     docker compose -f docker-compose.yml -f docker-compose.netem.yml up
# (Needs NET_ADMIN and the iproute2 package in the image; not tested here: this
# workplace's kernel has no netem and no Docker engine.)
services:
  camera:
    cap_add: [NET_ADMIN]
    entrypoint: ["sh", "-c", "tc qdisc add dev eth0 root netem delay ${NETEM_DELAY:-150ms} ${NETEM_JITTER:-0ms} distribution normal && exec \"$@\"", "--"]
    user: root
  server:
    cap_add: [NET_ADMIN]
    entrypoint: ["sh", "-c", "tc qdisc add dev eth0 root netem delay ${NETEM_DELAY:-150ms} ${NETEM_JITTER:-0ms} distribution normal && exec \"$@\"", "--"]
    user: root
