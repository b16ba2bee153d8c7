"""Size and decode speed of camera-frame codecs, measured on frames of a recorded dataset.

Usage: python benchmarks/dataset_codecs.py DATASET [--samples 96] [--codecs gzip4 blosc-zstd ...]
       [--long-route-samples 50900]

Each codec writes the first --samples samples of /observations/cameras (real rendered frames,
(3, H, W, 3) uint8 each) to a temporary HDF5 file laid out as mjdrive would store it, then reads
them back in chunk-aligned slices as the loader does. Reported per codec: KB per sample (file
bytes / samples, so HDF5 overhead included), compression ratio against raw, encode and decode
samples/s, whether the round trip is exact, and the size extrapolated to a long-route recording
(--long-route-samples, 50,900 in the 10-episode fast-preset recording). Decode figures are one
core's, read with HDF5's chunk cache off, in wall time and (in brackets) per CPU-second of this
process, which a loaded machine changes less; compare codecs within one run.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHUNK = 8


def _hdf5_codec(kwargs_fn, delta: bool = False):
    """A codec that is an HDF5 filter on (N, 3, H, W, 3) chunks of CHUNK samples; `delta` stores
    each frame minus the previous one of its chunk (mod 256) before the filter."""

    def write(f, frames):
        data = frames
        if delta:
            data = frames.copy()
            for c in range(0, len(frames), CHUNK):
                block = frames[c:c + CHUNK]
                data[c + 1:c + len(block)] = np.diff(block, axis=0)  # uint8 wraps: exact inverse by cumsum
        f.create_dataset("cameras", data=data, chunks=(CHUNK,) + frames.shape[1:], **kwargs_fn())

    def read(f, a, b):
        out = f["cameras"][a:b]
        if delta:
            for c in range(0, len(out), CHUNK):
                np.cumsum(out[c:c + CHUNK], axis=0, dtype=np.uint8, out=out[c:c + CHUNK])
        return out

    return write, read


def _image_codec(fmt: str, **save_kwargs):
    """One encoded image per camera per sample, as variable-length bytes in HDF5."""
    from PIL import Image

    def write(f, frames):
        import h5py

        enc = np.empty(frames.shape[:2], dtype=object)
        for i in range(frames.shape[0]):
            for v in range(frames.shape[1]):
                buf = io.BytesIO()
                Image.fromarray(frames[i, v]).save(buf, format=fmt, **save_kwargs)
                enc[i, v] = np.frombuffer(buf.getvalue(), dtype=np.uint8)
        ds = f.create_dataset("cameras", shape=frames.shape[:2], dtype=h5py.vlen_dtype(np.uint8),
                              chunks=(CHUNK, frames.shape[1]))
        ds[:] = enc
        f["cameras"].attrs["shape"] = frames.shape[2:]

    def read(f, a, b):
        enc = f["cameras"][a:b]
        h, w, c = f["cameras"].attrs["shape"]
        out = np.empty(enc.shape + (h, w, c), dtype=np.uint8)
        for i in range(enc.shape[0]):
            for v in range(enc.shape[1]):
                out[i, v] = np.asarray(Image.open(io.BytesIO(enc[i, v].tobytes())).convert("RGB"))
        return out

    return write, read


def _mjdrive_jpeg(quality: int | None):
    """mjdrive's own layout: one JPEG per chunk of 8 samples (mjdrive.data.dataset.encode_chunk)."""
    from mjdrive.data.dataset import DEFAULT_QUALITY, decode_chunk, encode_chunk

    def write(f, frames):
        import h5py

        q = quality or DEFAULT_QUALITY
        ds = f.create_dataset("cameras", shape=(-(-len(frames) // CHUNK),), dtype=h5py.vlen_dtype(np.uint8),
                              maxshape=(None,), chunks=(64,))
        ds[:] = [encode_chunk(frames[i:i + CHUNK], q) for i in range(0, len(frames), CHUNK)]
        ds.attrs["frame_shape"] = frames.shape[1:]

    def read(f, a, b):  # a, b on chunk boundaries, as the loader's chunk-aligned batches
        d = f["cameras"]
        return np.concatenate([decode_chunk(d[c], d.attrs["frame_shape"]) for c in range(a // CHUNK, -(-b // CHUNK))])

    return write, read


def codecs() -> dict:
    import hdf5plugin

    B, B2 = hdf5plugin.Blosc, hdf5plugin.Blosc2
    return {
        "gzip4": _hdf5_codec(lambda: dict(compression="gzip", compression_opts=4)),  # mjdrive-demos/1
        "gzip4-shuffle": _hdf5_codec(lambda: dict(compression="gzip", compression_opts=4, shuffle=True)),
        "blosc-lz4-shuffle": _hdf5_codec(lambda: dict(compression=B(cname="lz4", clevel=5, shuffle=B.SHUFFLE))),
        "blosc-lz4hc-shuffle": _hdf5_codec(lambda: dict(compression=B(cname="lz4hc", clevel=9, shuffle=B.SHUFFLE))),
        "blosc-zstd5-shuffle": _hdf5_codec(lambda: dict(compression=B(cname="zstd", clevel=5, shuffle=B.SHUFFLE))),
        "blosc-zstd5-bitshuffle": _hdf5_codec(lambda: dict(compression=B(cname="zstd", clevel=5,
                                                                         shuffle=B.BITSHUFFLE))),
        "blosc2-zstd5-shuffle": _hdf5_codec(lambda: dict(compression=B2(cname="zstd", clevel=5, filters=B2.SHUFFLE))),
        "blosc2-zstd5-delta": _hdf5_codec(lambda: dict(compression=B2(cname="zstd", clevel=5, filters=B2.DELTA))),
        "zstd9": _hdf5_codec(lambda: dict(compression=hdf5plugin.Zstd(clevel=9))),
        "framedelta-blosc-zstd5": _hdf5_codec(lambda: dict(compression=B(cname="zstd", clevel=5, shuffle=B.NOSHUFFLE)),
                                              delta=True),
        "framedelta-zstd9": _hdf5_codec(lambda: dict(compression=hdf5plugin.Zstd(clevel=9)), delta=True),
        "png6": _image_codec("PNG", compress_level=6),
        "webp-lossless": _image_codec("WEBP", lossless=True, quality=80, method=4),
        # webp lossless at method 6 / quality 100 measured 51.1 KB, < 1 sample/s to encode: dropped
        "jpeg-q90 (lossy)": _image_codec("JPEG", quality=90),
        "webp-q90 (lossy)": _image_codec("WEBP", quality=90),
        "jpeg-per-image-q70 (lossy)": _image_codec("JPEG", quality=70),
        "mjdrive-jpeg-chunk-q70 (lossy)": _mjdrive_jpeg(70),
        "mjdrive-jpeg-chunk-q90 (lossy)": _mjdrive_jpeg(90),
    }


def measure(name, codec, frames, tmpdir) -> dict:
    import h5py

    write, read = codec
    path = Path(tmpdir) / "codec.h5"
    t = time.perf_counter()
    with h5py.File(path, "w") as f:
        write(f, frames)
    enc_s = time.perf_counter() - t
    size = os.path.getsize(path)
    best, best_cpu, back = float("inf"), float("inf"), None
    for _ in range(3):  # best of 3: the machine is shared
        # HDF5's chunk cache off and the file reopened: the repeats must decode, not find the
        # chunks cached (96 samples at 96x54 fit in the 8 MiB cache)
        with h5py.File(path, "r", rdcc_nbytes=0) as f:
            t, c = time.perf_counter(), time.process_time()
            back = np.concatenate([read(f, a, min(a + 128, len(frames))) for a in range(0, len(frames), 128)])
            best, best_cpu = min(best, time.perf_counter() - t), min(best_cpu, time.process_time() - c)
    path.unlink()
    n = len(frames)
    return {"codec": name, "kb_per_sample": size / n / 1e3, "ratio": frames[0].nbytes * n / size,
            "encode_per_s": n / enc_s, "decode_per_s": n / best, "decode_cpu_per_s": n / best_cpu, "exact": bool(np.array_equal(back, frames)),
            "mean_abs_err": float(np.abs(back.astype(np.int16) - frames).mean())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--samples", type=int, default=96, help="samples of the dataset to measure on (from the start)")
    ap.add_argument("--codecs", nargs="*", help="a subset of the codec names (default: all; png and webp "
                                                 "take minutes)")
    ap.add_argument("--long-route-samples", type=int, default=50_900)
    args = ap.parse_args(argv)
    import h5py
    import hdf5plugin  # noqa: F401  registers the filters, for datasets already stored with one

    with h5py.File(args.dataset, "r") as f:
        frames = f["observations/cameras"][:args.samples]
    table = codecs()
    names = args.codecs or list(table)
    unknown = [n for n in names if n not in table]
    if unknown:
        sys.exit(f"unknown codec(s) {unknown}; choose from {list(table)}")
    print(f"{args.dataset}: {len(frames)} samples of {frames.shape[1:]} ({frames[0].nbytes / 1e3:.1f} KB raw each)")
    print(f"| codec | KB/sample | ratio | encode samples/s | decode samples/s (per CPU-second) | exact | "
          f"long route ({args.long_route_samples} samples) |")
    print("| --- | ---: | ---: | ---: | ---: | --- | ---: |")
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            r = measure(name, table[name], frames, tmp)
            long_mb = r["kb_per_sample"] * args.long_route_samples / 1e3
            exact = "yes" if r["exact"] else f"no (mean abs err {r['mean_abs_err']:.2f})"
            print(f"| {name} | {r['kb_per_sample']:.1f} | {r['ratio']:.1f} | {r['encode_per_s']:.0f} | "
                  f"{r['decode_per_s']:.0f} ({r['decode_cpu_per_s']:.0f}) | {exact} | {long_mb:,.0f} MB |", flush=True)


if __name__ == "__main__":
    main()
