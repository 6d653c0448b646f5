"""Makes `no_state_dict.pth`: efm3d-style torch checkpoint whose top-level dict has no
`state_dict` entry (the bad-input case of the model loader's tests).

Input: `heads_only.pth` of the EVL fixtures (a torch zip whose pickle is {'state_dict': {...}}).
The key string is renamed in the pickle (same length, so every opcode stays valid) and the zip
is rewritten with the same member names; no torch needed.

Usage: python3 make_no_state_dict.py VECTORS_DIR/evl/heads_only.pth no_state_dict.pth
"""
import sys
import zipfile

src, dst = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_STORED) as zout:
    for info in zin.infolist():
        data = zin.read(info.filename)
        if info.filename.endswith("data.pkl"):
            assert data.count(b"state_dict") == 1, "expected one `state_dict` key"
            data = data.replace(b"state_dict", b"model_dict")
        zout.writestr(info, data)
