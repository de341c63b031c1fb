"""Proposals sent over OpenIGTLink are read back by pyigtl's client: TRANSFORM of the pose, STRING with Q."""

import json
import threading

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdemo.errors import ConfigError
from usdemo.guide import Bound, FunctionScorer, Guide, make_sampler
from usdemo.guide.igtl_out import STRING_DEVICE, TRANSFORM_DEVICE, ProposalSender

pyigtl = pytest.importorskip("pyigtl")


def _wait_for(condition, timeout=10.0):
    done = threading.Event()
    for _ in range(int(timeout / 0.01)):
        if condition():
            return True
        done.wait(0.01)
    return condition()


def _decision():
    scorer = FunctionScorer(lambda q, w, ctx: 1.0 / (1.0 + np.abs(w[:, 2] - 8.0)))
    return Guide(scorer, make_sampler("cem"), Bound(), n=50).decide(None, [0.9, 0.1, -0.2, 0.3], [0, 0, 6.0, 0, 0, 0])


def test_proposal_read_back_by_pyigtl():
    d = _decision()
    with ProposalSender(port=0) as sender:
        host, port = sender.address
        assert host == "127.0.0.1"  # loopback unless told otherwise
        client = pyigtl.OpenIGTLinkClient(host=host, port=port)
        try:
            assert _wait_for(lambda: sender.clients == 1)
            assert sender.send(d) == 1
            transform = client.wait_for_message(TRANSFORM_DEVICE, timeout=10)
            text = client.wait_for_message(STRING_DEVICE, timeout=10)
        finally:
            client.stop()
    assert transform is not None and text is not None
    expected = Rotation.from_quat(d.proposed.quat_wxyz, scalar_first=True).as_matrix()
    assert np.allclose(transform.matrix[:3, :3], expected, atol=1e-6)
    assert np.allclose(transform.matrix[:3, 3], 0.0)
    payload = json.loads(text.string)
    assert payload["q"] == pytest.approx(d.proposed.q, abs=1e-6)
    assert payload["q_current"] == pytest.approx(d.current.q, abs=1e-6)
    assert payload["wrench"] == pytest.approx(list(d.proposed.wrench), abs=1e-6)
    assert payload["accepted"] and payload["advice"] == d.advice and payload["advice"].startswith("tilt ")
    assert payload["turn"] == d.to_dict()["turn"] and payload["margin"] is None and payload["why"] == d.why


def test_a_stay_says_so_in_the_string_message():
    from usdemo.guide.margin import STAY

    still = Guide(FunctionScorer(lambda q, w, ctx: np.zeros(len(q))), make_sampler("cem"), Bound(), n=20)
    d = still.decide(None, [0.9, 0.1, -0.2, 0.3], [0, 0, 6.0, 0, 0, 0])
    with ProposalSender(port=0) as sender:
        transform, text = sender.messages(d)
    payload = json.loads(text.string)
    assert payload["advice"] == "stay: no better pose within reach" == STAY and payload["accepted"] is False
    assert payload["q"] == payload["q_current"]
    assert np.allclose(transform.matrix[:3, :3], Rotation.from_quat(d.current.quat_wxyz, scalar_first=True).as_matrix())


def test_a_busy_port_is_a_clear_error():
    with ProposalSender(port=0) as first:
        with pytest.raises(ConfigError, match="pick another --igtl-port"):
            ProposalSender(port=first.address[1])


def test_the_switch_opens_and_closes_the_server_between_proposals():
    from usdemo.guide.igtl_out import SenderSwitch

    d = _decision()
    switch = SenderSwitch(on=False, port=0)
    assert switch.send(d) == 0 and not switch.on and switch.sent == 0
    switch.want(True)  # ticked while the loop runs: listening from its next proposal
    switch.send(d)
    assert switch.on and switch.address is not None and switch.sent == 1
    client = pyigtl.OpenIGTLinkClient(*switch.address)
    try:
        assert _wait_for(lambda: switch._sender.clients == 1)
        assert switch.send(d) == 1
        assert client.wait_for_message(STRING_DEVICE, timeout=10) is not None
    finally:
        client.stop()
    switch.want(False)
    assert switch.send(d) == 0 and not switch.on and switch.sent == 2
    switch.close()


def test_the_switch_turns_itself_off_with_the_reason_when_the_port_is_taken():
    import socket

    from usdemo.guide.igtl_out import SenderSwitch

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    try:
        switch = SenderSwitch(on=True, port=taken.getsockname()[1])
        assert switch.send(_decision()) == 0
        assert not switch.on and "cannot listen" in switch.error
        switch.want(True)  # asked again: the old reason is gone until it fails again
        assert switch.error == ""
        switch.close()
    finally:
        taken.close()
