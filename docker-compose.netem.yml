# A variant for hosts whose kernel has the netem qdisc (sch_netem): real `tc netem`
# instead of the user-space proxy. The camera's egress (frames) and the server's egress
# (commands) each get half the loop delay:
#   ISPACE_TOKEN=... NETEM_DELAY=300ms NETEM_JITTER=20ms \
#     docker compose -f docker-compose.yml -f docker-compose.netem.yml up
# (docker/netem-entrypoint.sh builds the tc command line; without a jitter it names no
# distribution, which tc would refuse. A jitter of 0ms is none: the default is not empty
# because podman-compose 1.0.3 leaves a variable with an empty default unsubstituted.)
# Needs NET_ADMIN, root in the container and the image's iproute2.
# This project's workplace kernel has NO netem qdisc: there tc refuses with "Specified
# qdisc kind is unknown" and the entrypoint stops the service with the reason.
# `docker/smoke.sh --netem` checks everything up to that refusal under podman; the
# delay itself is tested here only through `ispace netem` (docs/operations.md).
services:
  camera:
    cap_add: [NET_ADMIN]
    entrypoint: ["netem-entrypoint"]
    environment:
      NETEM_DELAY: ${NETEM_DELAY:-150ms}
      NETEM_JITTER: ${NETEM_JITTER:-0ms}
    user: root
  server:
    cap_add: [NET_ADMIN]
    entrypoint: ["netem-entrypoint"]
    environment:
      NETEM_DELAY: ${NETEM_DELAY:-150ms}
      NETEM_JITTER: ${NETEM_JITTER:-0ms}
    user: root
