# PostgreSQL from Debian's package, for registries-free hosts (deploy/compose.local.yml). It
# honours the official image's POSTGRES_USER / POSTGRES_PASSWORD / POSTGRES_DB on first start
# (postgres-entrypoint.sh) and keeps its data in /var/lib/postgresql/data, the volume.
ARG DEBIAN=localhost/debian-base
FROM ${DEBIAN}
RUN apt-get update && apt-get install -y --no-install-recommends postgresql \
    && rm -rf /var/lib/apt/lists/* \
    && mkdir -p /var/lib/postgresql/data /var/run/postgresql \
    && chown -R postgres:postgres /var/lib/postgresql /var/run/postgresql \
    && ln -s /usr/lib/postgresql/*/bin/* /usr/local/bin/
COPY deploy/local/postgres-entrypoint.sh /usr/local/bin/postgres-entrypoint.sh
ENV PGDATA=/var/lib/postgresql/data
USER postgres
EXPOSE 5432
ENTRYPOINT ["sh", "/usr/local/bin/postgres-entrypoint.sh"]
