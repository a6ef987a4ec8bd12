"""Graph census, frame accounting and compression levels (pure: no ROS graph)."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from ballplate_record.bag import frame_check
from ballplate_record.census import GraphCensus, read_metadata
from ballplate_record.mcap_rosbag import BagWriter


def test_census_names_unexpected_and_doubled_nodes_once():
    census = GraphCensus.of(['sim', '/reference', 'controller_x'], own='/recorder')
    assert census.observe([('sim', '/'), ('recorder', '/'), ('reference', '/')]) == []
    # another run's reference in a namespace, and a second /sim
    new = census.observe([('sim', '/'), ('sim', '/'), ('reference', '/other'), ('recorder', '/')])
    assert new == [('/other/reference', 'not a node of this run'), ('/sim', '2 nodes of this name at once')]
    assert census.observe([('sim', '/'), ('sim', '/'), ('reference', '/other')]) == []  # once each
    meta = read_metadata(census.metadata())
    assert meta['foreign'] == ['/other/reference', '/sim']
    assert meta['expected'] == ['/controller_x', '/recorder', '/reference', '/sim']
    assert set(meta['seen']) == {'/sim', '/recorder', '/reference', '/other/reference'}
    assert read_metadata(None) is None
    with pytest.raises(ValueError, match='ballplate_graph'):
        read_metadata({'foreign': 'not json'})
    with pytest.raises(ValueError, match='empty'):
        GraphCensus.of([' '], own='recorder')


def test_frame_check_on_the_lockstep_grid():
    # frame j at j / 120 s rounded to the 1 ms plant step (8 and 9 ms apart): hand count of a
    # run of 961 frames without frames 100..104 and 500
    t_ns = np.round(np.arange(961) * 1000 / 120).astype(np.int64) * 1_000_000
    keep = np.ones(961, bool)
    keep[100:105] = False
    keep[500] = False
    check = frame_check(np.concatenate([t_ns[keep], t_ns[[7]]]))  # a re-sent frame counts once
    assert (check['recorded'], check['expected'], check['missing']) == (955, 961, 6)
    assert [(round(a, 3), round(b, 3), n) for a, b, n in check['gaps']] == [(0.825, 0.875, 5), (4.158, 4.175, 1)]
    assert check['period_s'] == pytest.approx(1 / 120, rel=1e-9)
    # a real-time timer: each frame 0-3 ms late (intervals within half a period of 8.3 ms),
    # 10 frames skipped in one place
    rng = np.random.default_rng(0)
    t = np.arange(480) / 120 + rng.uniform(0.0, 0.003, 480)
    t = np.delete(t, range(200, 210))
    check = frame_check(np.round(t * 1e9).astype(np.int64))
    assert check['expected'] == 480 and check['missing'] == 10 and len(check['gaps']) == 1


@pytest.mark.parametrize('compression, level', [('zstd', 1), ('zstd', 19), ('lz4', 9), ('zstd', None)])
def test_compression_levels_write_files_mcap_reads(tmp_path, compression, level):
    rng = np.random.default_rng(1)
    payload = [bytes(rng.integers(0, 4, 4000, dtype=np.uint8)) for _ in range(60)]  # compressible
    path = tmp_path / 'x.mcap'
    bag = BagWriter(path, compression=compression, compression_level=level, chunk_size=32 * 1024)
    ch = bag.add_topic('/x', 'std_msgs/msg/String', 'string data')
    for i, data in enumerate(payload):
        bag.write(ch, data, i, i, i)
    bag.finish()
    with open(path, 'rb') as f:
        reader = make_reader(f)
        chunks = reader.get_summary().chunk_indexes
        got = [bytes(m.data) for _, _, m in reader.iter_messages()]
    assert got == payload
    assert {c.compression for c in chunks} == {compression} and len(chunks) > 1
    # zstd 1 vs 19 on the same data: the higher level is smaller (2 bits of entropy per byte)
    assert sum(c.compressed_size for c in chunks) < 0.5 * sum(len(p) for p in payload)


def test_bad_levels_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match=r'zstd level must be an integer in \[-7, 22\]'):
        BagWriter(tmp_path / 'a.mcap', compression='zstd', compression_level=30)
    with pytest.raises(ValueError, match="'none' has no level"):
        BagWriter(tmp_path / 'b.mcap', compression='none', compression_level=1)


def test_level_change_applies_to_later_chunks(tmp_path):
    path = tmp_path / 'x.mcap'
    data = bytes(np.random.default_rng(2).integers(0, 16, 200_000, dtype=np.uint8))
    bag = BagWriter(path, compression='zstd', compression_level=1)
    ch = bag.add_topic('/x', 'std_msgs/msg/String', 'string data')
    bag.write(ch, data, 0)
    bag.flush()
    bag.set_compression_level(19)
    bag.write(ch, data, 1)
    bag.finish()
    with open(path, 'rb') as f:
        first, second = make_reader(f).get_summary().chunk_indexes
    assert second.compressed_size < first.compressed_size
    assert json.dumps(bag.compression_level) == '19'
