#!/bin/sh
# Rebuilds captured.txt: what Hasomed's own ScienceMode libraries put on the wire, next to spinal's bytes.
#   SM3: smpt_rm3_V3.2.4b.zip from github.com/ScienceMode/ScienceMode3 ("04_C Library_/"), unzipped;
#        its linux x86_amd64 static libsmpt.a and headers (the RehaMove3's library, binary only).
#   SM4: the sources of github.com/ScienceMode/ScienceMode4_c_library (ScienceMode_Library/), built here.
# usage: tests/vectors/sciencemode3/capture.sh SM3_UNZIPPED_DIR SM4_LIBRARY_DIR  (from the repository root)
set -eu
SM3="$1/library/smpt_rm3_gcc_linux_x86_amd64_static"
SM4="$2"
HERE=tests/vectors/sciencemode3
OUT=$(mktemp -d)
gcc -O0 -w -I"$SM3/include/general" -I"$SM3/include/low-level" "$HERE/sm3_capture.c" "$SM3/lib/libsmpt.a" -o "$OUT/sm3_capture"
gcc -O0 -w -I"$SM3/include/general" -I"$SM3/include/low-level" "$HERE/sm3_server.c" "$SM3/lib/libsmpt.a" -o "$OUT/sm3_server"
INC=$(find "$SM4/include" -type d | sed 's/^/-I/' | tr '\n' ' ')
for f in $(find "$SM4/src" -name '*.c' ! -name '*windows*' ! -name '*macos*'); do
    gcc -c -O0 -w $INC "$f" -o "$OUT/$(basename "$f" .c).o"
done
ar rcs "$OUT/libsmpt4.a" "$OUT"/smpt_*.o
gcc -O0 -w $INC "$HERE/sm4_capture.c" "$OUT/libsmpt4.a" -o "$OUT/sm4_capture"
hex() { .venv/bin/python -c "from spinal.firmware_host.protocols import sciencemode4 as sm; print(' '.join(f'{b:02X}' for b in $1))"; }
P='(sm.Point(200, 20.5), sm.Point(100, 0.0), sm.Point(200, -20.5))'
{
    echo "## ScienceMode 3 library (RehaMove3), requests as written to the port"
    "$OUT/sm3_capture"
    echo "## ScienceMode 3 library (RehaMove3), acknowledgements as its device-side builders build them"
    "$OUT/sm3_server"
    echo "## ScienceMode 3 library (RehaMove3), its device-side extractors on spinal's bytes"
    echo "spinal Ll_Init measurement=1 n3: $(hex 'sm.encode(sm.LlInit(measurement=1), 3)')"
    "$OUT/sm3_server" ll_init $(hex 'sm.encode(sm.LlInit(measurement=1), 3)')
    echo "spinal Ll_Channel_Config black connector=1 n5: $(hex "sm.encode(sm.LlChannelConfig(2, 1, True, $P), 5)")"
    "$OUT/sm3_server" ll_channel_config $(hex "sm.encode(sm.LlChannelConfig(2, 1, True, $P), 5)")
    echo "spinal Ll_Channel_Config blue connector=0 n5: $(hex 'sm.encode_biphasic_config(5, 1, 20.5, 200, 0, 100)')"
    "$OUT/sm3_server" ll_channel_config $(hex 'sm.encode_biphasic_config(5, 1, 20.5, 200, 0, 100)')
    echo "## ScienceMode 4 library (P24), the same requests and acknowledgements"
    "$OUT/sm4_capture"
} > "$HERE/captured.txt"
rm -r "$OUT"
