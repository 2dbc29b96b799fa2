# One ward in containers: the router, three simulated beds, the estimator, the logger and the viewer,
# every link TLS with mutual authentication, user/password and access control (docs/deployment.md,
# docs/adr/0080-ward-security.md).
#
#   docker compose -f compose/compose.yaml -p ward-w1 up --build
#   then open http://127.0.0.1:9090 (the viewer; published on the docker host's loopback only)
#
# The `pki` service makes the ward's CA, every identity's certificate, key and password, and their
# zenoh configurations into the `pki` volume once; the others wait for it. On real hosts each host
# gets only its own key, certificate and configuration (docs/deployment.md).
#
# A simulated bed is one container running the pair `musclemon simulate arduino` (a virtual Arduino
# on a pseudo-terminal) and `musclemon acquisition` reading it: a pseudo-terminal cannot be shared
# between containers. On a real bed host the acquisition reads /dev/ttyACM0 (`devices:`).
#
# tests/layout/test_compose.py checks this file against the compose specification's JSON schema and runs
# every service's command line as a plain process, one network namespace per service (as root; else on
# loopback with only the endpoints and the viewer's binding changed).

x-musclemon: &musclemon
  image: musclemon:0.1
  build:
    context: ..
    dockerfile: compose/Dockerfile
  init: true
  restart: unless-stopped
  stop_grace_period: 20s
  depends_on:
    pki:
      condition: service_completed_successfully

services:
  pki:
    image: musclemon:0.1
    build:
      context: ..
      dockerfile: compose/Dockerfile
    restart: "no"
    command: [musclemon, pki, ward, --dir, /etc/musclemon/pki, --ward, w1, --beds, "1-3",
              --router-dns, router, --router-dns, localhost, --router-ip, 127.0.0.1,
              --router-endpoint, "tls/router:7447", --listen, "tls/0.0.0.0:7447"]
    volumes:
      - pki:/etc/musclemon/pki

  router:
    <<: *musclemon
    hostname: router
    command: [musclemon, router, --ward, w1, --config, /etc/musclemon/router.json5]
    volumes:
      - pki:/etc/musclemon/pki:ro
      - ./router-secure.json5:/etc/musclemon/router.json5:ro
    ports:
      - "7447:7447"

  bed-1:
    <<: *musclemon
    hostname: bed-w1-1
    command: [sh, -c, "[ -f /var/lib/musclemon/bed.toml ] || cp /usr/share/musclemon/bed.toml /var/lib/musclemon/bed.toml;
      musclemon simulate arduino --setup /var/lib/musclemon/bed.toml --link /run/musclemon/tty --seed 1 --rate-hz 100 &
      exec musclemon acquisition --ward w1 --bed 1 --port /run/musclemon/tty --setup /var/lib/musclemon/bed.toml
      --config /etc/musclemon/pki/bed-w1-1.json5"]
    volumes:
      - pki:/etc/musclemon/pki:ro
      - bed-1:/var/lib/musclemon
    tmpfs:
      - /run/musclemon

  bed-2:
    <<: *musclemon
    hostname: bed-w1-2
    command: [sh, -c, "[ -f /var/lib/musclemon/bed.toml ] || cp /usr/share/musclemon/bed.toml /var/lib/musclemon/bed.toml;
      musclemon simulate arduino --setup /var/lib/musclemon/bed.toml --link /run/musclemon/tty --seed 2 --rate-hz 100 &
      exec musclemon acquisition --ward w1 --bed 2 --port /run/musclemon/tty --setup /var/lib/musclemon/bed.toml
      --config /etc/musclemon/pki/bed-w1-2.json5"]
    volumes:
      - pki:/etc/musclemon/pki:ro
      - bed-2:/var/lib/musclemon
    tmpfs:
      - /run/musclemon

  bed-3:
    <<: *musclemon
    hostname: bed-w1-3
    command: [sh, -c, "[ -f /var/lib/musclemon/bed.toml ] || cp /usr/share/musclemon/bed.toml /var/lib/musclemon/bed.toml;
      musclemon simulate arduino --setup /var/lib/musclemon/bed.toml --link /run/musclemon/tty --seed 3 --rate-hz 100 &
      exec musclemon acquisition --ward w1 --bed 3 --port /run/musclemon/tty --setup /var/lib/musclemon/bed.toml
      --config /etc/musclemon/pki/bed-w1-3.json5"]
    volumes:
      - pki:/etc/musclemon/pki:ro
      - bed-3:/var/lib/musclemon
    tmpfs:
      - /run/musclemon

  estimator:
    <<: *musclemon
    command: [musclemon, estimator, --ward, w1, --beds, "1-3", --config, /etc/musclemon/pki/estimator-w1.json5]
    volumes:
      - pki:/etc/musclemon/pki:ro

  logger:
    <<: *musclemon
    command: [musclemon, logger, --ward, w1, --out, /var/lib/musclemon/mcap,
              --record-estimates, recompute,  # the ward's recording policy (docs/adr/0091-recording-policy.md)
              --config, /etc/musclemon/pki/logger-w1.json5]
    volumes:
      - pki:/etc/musclemon/pki:ro
      - mcap:/var/lib/musclemon/mcap

  viewer:
    <<: *musclemon
    # --bind 0.0.0.0 inside the container only; the ports below publish on the docker host's loopback.
    command: [musclemon, viewer, --ward, w1, --beds, "1-3", --serve-web, --bind, 0.0.0.0,
              --web-port, "9090", --grpc-port, "9876", --no-publish-alarms,
              --config, /etc/musclemon/pki/viewer-w1.json5]
    volumes:
      - pki:/etc/musclemon/pki:ro
    ports:
      - "127.0.0.1:9090:9090"
      - "127.0.0.1:9876:9876"

volumes:
  pki:
  bed-1:
  bed-2:
  bed-3:
  mcap:
