"""Frames compressed outside HDF5 and written as direct chunks: the same bytes the filter writes."""

import h5py
import hdf5plugin
import numpy as np
import pytest
from recording_data import make_data, write_full

from usdemo.recording import Recording
from usdemo.recording.chunks import ChunkPool, codec_for, decode_lz4, encode_lz4, read_chunk


def _frames(n=4, shape=(48, 64, 3), seed=1):
    """Ultrasound-like frames: dark, speckled, compressible; the last one pure noise (incompressible)."""
    rng = np.random.default_rng(seed)
    speckle = rng.integers(0, 60, (n,) + shape) * (rng.random((n,) + shape[:2] + (1,)) < 0.4)
    frames = speckle.astype(np.uint8)
    frames[-1] = rng.integers(0, 256, shape, dtype=np.uint8)
    return frames


@pytest.mark.parametrize("block", [0, 1000, 4096])
def test_encoded_chunks_have_the_filters_framing(tmp_path, block):
    # The LZ4 blocks themselves may differ by a byte between LZ4 library versions (the
    # filter bundles its own); the framing and what decodes from it must not.
    frames = _frames()
    with h5py.File(tmp_path / "f.h5", "w") as f:
        ds = f.create_dataset("v", data=frames, chunks=(1,) + frames.shape[1:], **hdf5plugin.LZ4(nbytes=block))
        codec = codec_for(ds)
        assert codec is not None and codec.name == "lz4"
        for i, frame in enumerate(frames):
            mask, stored = ds.id.read_direct_chunk((i, 0, 0, 0))
            assert mask == 0
            ours = codec.encode(memoryview(frame).cast("B"))
            assert ours[:12] == stored[:12]  # size and block size headers
            assert decode_lz4(stored, frame.nbytes) == frame.tobytes() == decode_lz4(ours, frame.nbytes)
            ds.id.write_direct_chunk((i, 0, 0, 0), ours)  # and HDF5's filter decodes ours
        np.testing.assert_array_equal(ds[...], frames)
    # the last (noise) frame is stored uncompressed inside the filter's framing
    raw = encode_lz4(frames[-1].tobytes())
    assert len(raw) == 16 + frames[-1].nbytes


def test_direct_chunks_read_back_bit_identical_with_plain_h5py(tmp_path):
    frames = _frames(6)
    with h5py.File(tmp_path / "d.h5", "w") as f:
        ds = f.create_dataset("v", shape=(0,) + frames.shape[1:], maxshape=(None,) + frames.shape[1:], dtype=np.uint8,
                              chunks=(1,) + frames.shape[1:], **hdf5plugin.LZ4())
        pool = ChunkPool(2)
        try:
            futures = pool.encode(codec_for(ds), frames)
            ds.resize(len(frames), axis=0)
            for i, fut in enumerate(futures):
                ds.id.write_direct_chunk((i, 0, 0, 0), fut.result())
        finally:
            pool.close()
    with h5py.File(tmp_path / "d.h5", "r") as f:  # plain h5py: HDF5 runs the filter
        np.testing.assert_array_equal(f["v"][...], frames)
        codec = codec_for(f["v"])
        for i in range(len(frames)):
            np.testing.assert_array_equal(read_chunk(f["v"], i, codec), frames[i])


def test_damaged_chunk_is_an_error_not_garbage():
    good = encode_lz4(_frames(1)[0].tobytes())
    with pytest.raises(ValueError, match="lz4 chunk cut short"):
        decode_lz4(good[:-10])
    with pytest.raises(ValueError, match="expected 123"):
        decode_lz4(good, expected_size=123)
    with pytest.raises(ValueError, match="shorter than its header"):
        decode_lz4(good[:5])


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_parallel_writer_file_equals_serial_writer_file(tmp_path, compression):
    data = make_data()
    paths = {}
    for threads in (0, 2):
        paths[threads] = tmp_path / f"w{threads}.h5"
        write_full(paths[threads], data, compression=compression, swmr=True, compress_threads=threads)
    with h5py.File(paths[0], "r") as a, h5py.File(paths[2], "r") as b:
        fa, fb = a["video/frames"], b["video/frames"]
        assert fa.compression == fb.compression and fa.compression_opts == fb.compression_opts
        assert fa.chunks == fb.chunks
        np.testing.assert_array_equal(fb[...], data["video"]["data"])
        for i in range(fa.shape[0]):
            (ma, ca), (mb, cb) = fa.id.read_direct_chunk((i, 0, 0, 0)), fb.id.read_direct_chunk((i, 0, 0, 0))
            assert ma == mb == 0 and ca[:12] == cb[:12]
    with Recording.open(paths[2]) as rec:
        np.testing.assert_array_equal(rec.frames(range(rec.n_frames)), data["video"]["data"])
        assert rec.counters["video"]["written"] == len(data["video"]["t_ns"])


def test_filters_without_a_codec_keep_the_hdf5_path(tmp_path):
    from usdemo.recording import RecordingWriter

    with RecordingWriter(tmp_path / "z.h5", subject="S1", frame_shape=(8, 8), compression="zstd-1") as w:
        assert w.video_writer == "serial"
        w.append("video", np.full((8, 8, 3), 7, np.uint8), 5)
    with RecordingWriter(tmp_path / "l.h5", subject="S1", frame_shape=(8, 8)) as w:
        assert w.video_writer == "parallel"
    with Recording.open(tmp_path / "z.h5") as rec:
        assert int(rec.frame(0).sum()) == 7 * 8 * 8 * 3


def test_frame_decoder_reads_frames_in_parallel_and_reports_bad_ones(tmp_path):
    from usdemo.recording.chunks import FrameDecoder

    data = make_data()
    for compression in ("lz4", "zstd-1"):
        path = tmp_path / f"{compression}.h5"
        write_full(path, data, compression=compression)
        with Recording.open(path) as rec:
            dec = FrameDecoder(rec, threads=2)
            try:
                assert (dec.codec is not None) == (compression == "lz4")
                out = dec.decode([3, 0, 7, 10_000])
                assert [i for i, _ in out] == [3, 0, 7, 10_000]
                for i, frame in out[:3]:
                    np.testing.assert_array_equal(frame, data["video"]["data"][i])
                    assert not frame.flags.writeable
                assert isinstance(out[3][1], Exception)
            finally:
                dec.close()
