"""Gap accounting of streams whose publisher sends one message per n periods or per n inputs.

The sim bridge publishes ground truth every ``ground_truth_every`` emulator periods and the
contact relay one location per ``every`` ground-truth samples; the recorder counted every skipped
period or sample as a lost message (thousands per experiment: ``recorder_missing``), which hid the
real losses. These tests feed the recorder's own stream rules (the spec the recorder service uses)
into its gap tracker: a decimated stream without losses reports 0, and one real loss reports 1.
"""

from __future__ import annotations

import pytest

from anycontact.common import messages as m
from anycontact.common.recording.gaps import GapTracker
from anycontact.common.recording.streams import make_spec


def _missing(stream: str, msgs: list) -> int:
    spec = make_spec(stream)
    gaps = GapTracker()
    for msg in msgs:
        _, seq, _ = spec.to_record(spec.decode(m.encode(msg)))
        gaps.observe(stream, seq)
    return gaps.total_missing


@pytest.mark.parametrize("every", [1, 2, 3])
def test_decimated_ground_truth_across_the_uint16_wrap_has_no_false_losses(every):
    fri = [(65500 + every * k) & 0xFFFF for k in range(60)]  # wraps past 65535
    msgs = [m.GroundTruth(fri_seq=s, every=every) for s in fri]
    assert _missing("ground_truth", msgs) == 0
    del msgs[40]  # one message really lost (after the wrap)
    assert _missing("ground_truth", msgs) == 1


def test_ground_truth_published_by_the_robot_every_second_cycle_counts_on_its_seq():
    msgs = [m.GroundTruth(seq=2 * k, fri_seq=(7 + 2 * k) & 0xFFFF, every=2) for k in range(1, 50)]
    assert _missing("ground_truth", msgs) == 0
    del msgs[10:13]
    assert _missing("ground_truth", msgs) == 3


def test_without_the_stride_a_decimated_stream_reads_as_losses():
    """The artefact the field removes: every=1 (an old publisher) on a stream that skips periods."""
    msgs = [m.GroundTruth(fri_seq=2 * k) for k in range(100)]
    assert _missing("ground_truth", msgs) == 99


def test_relay_locations_count_on_their_own_publication_counter():
    # the relay's frame_seq counts ground-truth samples (every 3rd relayed); pub_seq is contiguous
    msgs = [m.ContactLocation(frame_seq=3 * (k + 1), pub_seq=k) for k in range(30)]
    assert _missing("contacts", msgs) == 0
    del msgs[5]
    assert _missing("contacts", msgs) == 1
