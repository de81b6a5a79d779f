# A variant for hosts whose kernel has the netem qdisc: real `tc netem` instead of the
# user-space proxy. The camera's egress (frames) and the server's egress (commands) each
# get half the loop delay:
#   ISPACE_TOKEN=... NETEM_DELAY=300ms NETEM_JITTER=20ms \
#     docker compose -f docker-compose.yml -f docker-compose.netem.yml up
# (docker/netem-entrypoint.sh builds the tc command line; without NETEM_JITTER it names
# no distribution, which tc would refuse.)
# (Needs NET_ADMIN and the iproute2 package in the image; not tested here: this
# workplace's kernel has no netem and no Docker engine.)
services:
  camera:
    cap_add: [NET_ADMIN]
    entrypoint: ["netem-entrypoint"]
    environment:
      NETEM_DELAY: ${NETEM_DELAY:-150ms}
      NETEM_JITTER: ${NETEM_JITTER:-}
    user: root
  server:
    cap_add: [NET_ADMIN]
    entrypoint: ["netem-entrypoint"]
    environment:
      NETEM_DELAY: ${NETEM_DELAY:-150ms}
      NETEM_JITTER: ${NETEM_JITTER:-}
    user: root
