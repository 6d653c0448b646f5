#!/usr/bin/env bash
# Makes a private CA and one certificate per name (the name is the certificate's common name,
# which the router's access control matches), for egovox's mutual-TLS zenoh configs.
#   deploy/make-certs.sh OUT_DIR router replayer lifter detector ...
# Writes OUT_DIR/ca.pem (+ ca-key.pem, keep it offline) and OUT_DIR/NAME.pem + NAME-key.pem.
# Certificates are valid for DNS names NAME, localhost and router, and 127.0.0.1, for DAYS days
# (default 365). P-256 keys.
set -euo pipefail
out=${1:?usage: make-certs.sh OUT_DIR NAME...}
shift
days=${DAYS:-365}
mkdir -p "$out"
cd "$out"
if [ ! -f ca.pem ]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout ca-key.pem -out ca.pem -days "$days" -subj "/CN=egovox-ca" 2>/dev/null
fi
for name in "$@"; do
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$name-key.pem" -out "$name.csr" -subj "/CN=$name" 2>/dev/null
    printf 'subjectAltName=DNS:%s,DNS:localhost,DNS:router,IP:127.0.0.1\nextendedKeyUsage=serverAuth,clientAuth\n' \
        "$name" > "$name.ext"
    openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial \
        -out "$name.pem" -days "$days" -extfile "$name.ext" 2>/dev/null
    rm -f "$name.csr" "$name.ext"
done
chmod 600 ./*-key.pem
