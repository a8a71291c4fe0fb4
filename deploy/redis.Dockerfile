# The Redis stand-in of deploy/compose.local.yaml: Debian's redis-server on the mmdebstrap base
# (python -m deploy.images), for machines that cannot pull the public redis image.
ARG BASE=tandem-base:bookworm
FROM ${BASE}
# As in the public image: the data directory is the volume's mount point, owned by the redis user.
RUN mkdir -p /data && chown redis:redis /data
USER redis
WORKDIR /data
EXPOSE 6379
CMD ["redis-server", "--dir", "/data"]
