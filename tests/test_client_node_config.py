"""A SuperNode's node config names its EV: a bad one is a clear error before any training."""

from __future__ import annotations

import pytest

from client.client_app import ev_of_node


def test_partition_id_and_fleet_size():
    assert ev_of_node({"partition-id": 2, "num-partitions": 3}, 3) == (2, 3)
    assert ev_of_node({"partition-id": "0"}, 30) == (0, 30)


@pytest.mark.parametrize(("node_config", "message"), [
    ({}, "node config has no partition-id"),
    ({"partition-id": 3, "num-partitions": 3}, "partition-id 3 outside the fleet's EVs 0..2"),
    ({"partition-id": -1, "num-partitions": 3}, "partition-id -1 outside"),
    ({"partition-id": "ev-1", "num-partitions": 3}, "must be whole numbers"),
    ({"partition-id": 0, "num-partitions": 4}, "num-partitions 4 differs from the run's num-evs 3"),
])
def test_a_bad_node_config_names_the_key(node_config, message):
    with pytest.raises(ValueError) as err:
        ev_of_node(node_config, 3)
    assert message in str(err.value)
