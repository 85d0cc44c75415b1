#!/usr/bin/env python3
"""Writes the hand-made seeds of tests/fuzz/corpus (small valid inputs of each format, so that
libFuzzer starts past the parsers' first checks). Run from the project root; the seeds made from
the project's own files and outputs (scenes, configs, calibration files) are copied by hand, see
tests/fuzz/README.md."""
import json, math, os, struct, zlib

ROOT = os.path.join("tests", "fuzz", "corpus")


def put(target, name, data):
    os.makedirs(os.path.join(ROOT, target), exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(os.path.join(ROOT, target, name), "wb") as f:
        f.write(data)


def png(w, h, channels, pixel):
    """A PNG of 8-bit grey (1) or RGB (3) pixels, pixel(x, y) -> tuple."""
    color = {1: 0, 3: 2}[channels]
    raw = b"".join(b"\0" + bytes(v for x in range(w) for v in pixel(x, y)) for y in range(h))
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, color, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def bmp(w, h, pixel):
    row = (3 * w + 3) // 4 * 4
    body = b"".join(bytes(v for x in range(w) for v in reversed(pixel(x, y))).ljust(row, b"\0")
                    for y in reversed(range(h)))
    header = struct.pack("<2sIHHI", b"BM", 54 + len(body), 0, 0, 54)
    info = struct.pack("<IiiHHIIiiII", 40, w, h, 1, 24, 0, len(body), 2835, 2835, 0, 0)
    return header + info + body


def tiff(w, h, pixel):
    """An uncompressed 8-bit RGB baseline TIFF, one strip."""
    data = bytes(v for y in range(h) for x in range(w) for v in pixel(x, y))
    entries = [(256, 3, 1, w), (257, 3, 1, h), (258, 3, 1, 8), (259, 3, 1, 1), (262, 3, 1, 2),
               (273, 4, 1, 8), (277, 3, 1, 3), (278, 3, 1, h), (279, 4, 1, len(data)),
               (284, 3, 1, 1)]
    ifd_at = 8 + len(data)
    out = struct.pack("<2sHI", b"II", 42, ifd_at) + data + struct.pack("<H", len(entries))
    for tag, typ, count, value in entries:
        out += struct.pack("<HHI", tag, typ, count) + (
            struct.pack("<HH", value, 0) if typ == 3 else struct.pack("<I", value))
    return out + struct.pack("<I", 0)


def texture(shift):
    return lambda x, y: [((x + shift) * 37 + y * 91) % 251, ((x + shift) * 17) % 256, (y * 29) % 256]


def image_pairs():
    for fmt, make in ((0, lambda s: png(40, 24, 3, texture(s))), (3, lambda s: bmp(40, 24, texture(s))),
                      (2, lambda s: tiff(40, 24, texture(s)))):
        left, right = make(0), make(3)
        put("image_pair", f"pair_{fmt}", bytes([fmt]) + struct.pack("<H", len(left)) + left + right)
    grey = png(40, 24, 1, lambda x, y: [(x * 37 + y * 91) % 251])
    put("image_pair", "pair_grey", bytes([0]) + struct.pack("<H", len(grey)) + grey + grey)
    small = png(40, 24, 3, texture(0))
    other = png(24, 40, 3, texture(0))
    put("image_pair", "pair_sizes", bytes([0]) + struct.pack("<H", len(small)) + small + other)


TETRA_V = [(0, 0, 0), (10, 0, 0), (0, 10, 0), (0, 0, 10)]
TETRA_F = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]


def meshes():
    ply = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n" \
          "property float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n"
    ply += "".join(f"{x} {y} {z}\n" for x, y, z in TETRA_V)
    ply += "".join(f"3 {a} {b} {c}\n" for a, b, c in TETRA_F)
    put("mesh", "tetra_ply", b"\x00" + ply.encode())
    stl = "solid t\n"
    for f in TETRA_F:
        stl += " facet normal 0 0 0\n  outer loop\n" + "".join(
            "   vertex {} {} {}\n".format(*TETRA_V[i]) for i in f) + "  endloop\n endfacet\n"
    put("mesh", "tetra_stl", b"\x01" + (stl + "endsolid t\n").encode())
    binary = b"\0" * 80 + struct.pack("<I", len(TETRA_F))
    for f in TETRA_F:
        binary += struct.pack("<3f", 0, 0, 0) + b"".join(struct.pack("<3f", *TETRA_V[i]) for i in f)
        binary += b"\0\0"
    put("mesh", "tetra_stl_binary", b"\x01" + binary)
    obj = "".join("v {} {} {}\n".format(*v) for v in TETRA_V) + "vt 0 0\nvt 1 0\nvt 0 1\n"
    obj += "".join("f {}/1 {}/2 {}/3\n".format(a + 1, b + 1, c + 1) for a, b, c in TETRA_F)
    put("mesh", "tetra_obj", b"\x02" + obj.encode())
    positions = b"".join(struct.pack("<3f", *v) for v in TETRA_V)
    indices = b"".join(struct.pack("<3H", *f) for f in TETRA_F)
    buf = positions + indices
    import base64
    gltf = {"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "scene": 0,
            "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
            "buffers": [{"byteLength": len(buf),
                         "uri": "data:application/octet-stream;base64," + base64.b64encode(buf).decode()}],
            "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(positions)},
                            {"buffer": 0, "byteOffset": len(positions), "byteLength": len(indices)}],
            "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                           "min": [0, 0, 0], "max": [10, 10, 10]},
                          {"bufferView": 1, "componentType": 5123, "count": 12, "type": "SCALAR"}]}
    put("mesh", "tetra_gltf", b"\x03" + json.dumps(gltf).encode())
    off = "OFF\n4 4 6\n" + "".join("{} {} {}\n".format(*v) for v in TETRA_V)
    off += "".join("3 {} {} {}\n".format(*f) for f in TETRA_F)
    put("mesh", "tetra_off", b"\x05" + off.encode())


def ball(n):
    c = (n - 1) / 2
    return [1000.0 if (x - c) ** 2 + (y - c) ** 2 + (z - c) ** 2 < (n / 3) ** 2 else 0.0
            for z in range(n) for y in range(n) for x in range(n)]


def volumes():
    n = 12  # vtkNrrdReader takes a first axis of under 10 voxels for vector components
    voxels = ball(n)
    hdr = bytearray(348)
    struct.pack_into("<i", hdr, 0, 348)
    struct.pack_into("<8h", hdr, 40, 3, n, n, n, 1, 1, 1, 1)
    struct.pack_into("<hh", hdr, 70, 16, 32)  # float32
    struct.pack_into("<8f", hdr, 76, 1, 0.05, 0.05, 0.05, 1, 1, 1, 1)
    struct.pack_into("<f", hdr, 108, 352)  # vox_offset
    struct.pack_into("<f", hdr, 112, 1)  # scl_slope
    struct.pack_into("<h", hdr, 252, 0)  # qform_code
    struct.pack_into("<h", hdr, 254, 1)  # sform_code
    struct.pack_into("<4f", hdr, 280, 0.05, 0, 0, 0)
    struct.pack_into("<4f", hdr, 296, 0, 0.05, 0, 0)
    struct.pack_into("<4f", hdr, 312, 0, 0, 0.05, 0)
    hdr[344:348] = b"n+1\0"
    put("volume", "ball_nii", b"\x00" + bytes(hdr) + b"\0\0\0\0" + struct.pack(f"<{n**3}f", *voxels))
    nrrd = (f"NRRD0004\ntype: float\ndimension: 3\nspace: left-posterior-superior\n"
            f"sizes: {n} {n} {n}\nspace directions: (0.05,0,0) (0,0.05,0) (0,0,0.05)\n"
            f"kinds: domain domain domain\nendian: little\nencoding: raw\nspace origin: (0,0,0)\n\n").encode()
    put("volume", "ball_nrrd", b"\x01" + nrrd + struct.pack(f"<{n**3}f", *voxels))
    ascii_nrrd = (f"NRRD0004\ntype: short\ndimension: 3\nsizes: {n} {n} {n}\n"
                  f"space: right-anterior-superior\nspace directions: (0.05,0,0) (0,0.05,0) (0,0,0.05)\n"
                  f"encoding: ascii\n\n" + " ".join(str(int(v)) for v in voxels) + "\n").encode()
    put("volume", "ball_nrrd_ascii", b"\x01" + ascii_nrrd)


def landmarks():
    points = [(1.0, 2.0, 3.0), (4.5, -1.0, 2.0), (0.0, 0.0, 7.25)]
    mrk = {"@schema": "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/"
                      "Markups/Resources/Schema/markups-schema-v1.0.0.json#",
           "markups": [{"type": "Fiducial", "coordinateSystem": "LPS", "coordinateUnits": "mm",
                        "controlPoints": [{"id": str(i + 1), "label": str(i + 1),
                                           "position": list(p), "positionStatus": "defined"}
                                          for i, p in enumerate(points)]}]}
    put("landmarks", "points_mrk", b"\x00" + json.dumps(mrk, indent=1).encode())
    fcsv = "# Markups fiducial file version = 4.11\n# CoordinateSystem = LPS\n" \
           "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n"
    fcsv += "".join(f"vtkMRMLMarkupsFiducialNode_{i},{x},{y},{z},0,0,0,1,1,1,0,{i + 1},,\n"
                    for i, (x, y, z) in enumerate(points))
    put("landmarks", "points_fcsv", b"\x01" + fcsv.encode())
    put("landmarks", "points_csv", b"\x02" + ("# RAS\nx,y,z\n" + "".join(
        f"{x},{y},{z}\n" for x, y, z in points)).encode())
    put("landmarks", "points_lps_csv", b"\x03" + "".join(f"{x},{y},{z}\n" for x, y, z in points).encode())


def clouds():
    pts = []
    for i in range(60):
        a, r = i * 0.7, 1 + (i % 7) * 0.3
        pts.append((r * math.cos(a), r * math.sin(a), 0.1 * (i % 5), 200, 40 + i, 90, 1 + i % 6))
    head = "ply\nformat {}\nelement vertex 60\nproperty float x\nproperty float y\nproperty float z\n" \
           "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar label\nend_header\n"
    put("cloud", "ring_ascii", head.format("ascii 1.0") + "".join(
        "{:.4f} {:.4f} {:.4f} {} {} {} {}\n".format(*p) for p in pts))
    put("cloud", "ring_binary", head.format("binary_little_endian 1.0").encode() + b"".join(
        struct.pack("<3f4B", *p) for p in pts))
    put("cloud", "one_point", head.replace("60", "1").format("ascii 1.0") + "0 0 0 1 2 3 1\n")


image_pairs()
meshes()
volumes()
landmarks()
clouds()
