#!/bin/sh
# Certificates for the Zenoh ground link (docs/zenoh_security.md): a private CA and one
# key + certificate per identity, signed by it. The access control rules of router.json5
# match the certificates' common names (CN).
#
#   docker/zenoh_secure/make_certs.sh DIR [HOST]
#
# DIR receives ca.pem (give it to every node), ca.key (keep it offline: it signs new
# identities), and NAME.pem + NAME.key for router, vehicle-1, gcs-operator, gcs-viewer.
# HOST (default zenohd) is the router's name as clients connect to it (certificate subject
# alternative name, checked by the clients); localhost and 127.0.0.1 are always included.
# Keys are EC P-256, certificates valid 825 days. Needs the openssl command (1.1.1 or 3.x).
set -eu
dir=${1:?usage: make_certs.sh DIR [HOST]}
host=${2:-zenohd}
mkdir -p "$dir"
umask 077
cd "$dir"
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 825 \
    -keyout ca.key -out ca.pem -subj "/CN=monoflight ground CA" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
for name in router vehicle-1 gcs-operator gcs-viewer; do
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
        -keyout "$name.key" -out "$name.csr" -subj "/CN=$name" 2>/dev/null
    {
        echo "basicConstraints=CA:FALSE"
        echo "keyUsage=critical,digitalSignature"
        echo "extendedKeyUsage=serverAuth,clientAuth"
        if [ "$name" = router ]; then
            echo "subjectAltName=DNS:$host,DNS:localhost,IP:127.0.0.1"
        else
            echo "subjectAltName=DNS:$name"
        fi
    } > "$name.ext"
    openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial \
        -days 825 -out "$name.pem" -extfile "$name.ext" 2>/dev/null
    rm -f "$name.csr" "$name.ext"
done
rm -f ca.srl
chmod 644 ca.pem ./*.pem
echo "certificates in $dir: ca.pem, router, vehicle-1, gcs-operator, gcs-viewer (.pem + .key)"
