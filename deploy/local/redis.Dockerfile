# Redis from Debian's package, for registries-free hosts (deploy/compose.local.yml). The
# compose file gives the command (`redis-server ... --requirepass "$REDISCLI_AUTH"`); AOF files
# go to /data, the volume, like the official image's.
ARG DEBIAN=localhost/debian-base
FROM ${DEBIAN}
RUN apt-get update && apt-get install -y --no-install-recommends redis-server redis-tools \
    && rm -rf /var/lib/apt/lists/* && mkdir -p /data && chown redis:redis /data
USER redis
WORKDIR /data
EXPOSE 6379
CMD ["redis-server", "--protected-mode", "no"]
