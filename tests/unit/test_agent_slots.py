"""AgentSlots: stable ids and slots, the lowest free slot to a newcomer (hand-worked sequences)."""

import pytest

from map_sim.backends.slots import AgentSlots


def place(slots, keys):
    uid, slot = slots.place(keys)
    return uid.tolist(), slot.tolist()


def test_ids_in_order_of_first_sight_and_slots_kept_while_in_view():
    s = AgentSlots(4)
    assert place(s, ["a", "b", "c"]) == ([0, 1, 2], [0, 1, 2])
    # b leaves: its slot 1 is the lowest free one, and the newcomer d takes it
    assert place(s, ["a", "c", "d"]) == ([0, 2, 3], [0, 2, 1])
    # b comes back with its old id but the next free slot (3); a and c keep theirs in any order
    assert place(s, ["c", "b", "a", "d"]) == ([2, 1, 0, 3], [2, 3, 0, 1])


def test_several_newcomers_take_the_free_slots_lowest_first_in_key_order():
    s = AgentSlots(5)
    place(s, ["a", "b", "c", "d"])
    assert place(s, ["x", "b", "y", "d"]) == ([4, 1, 5, 3], [0, 1, 2, 3])


def test_an_empty_view_frees_every_slot():
    s = AgentSlots(2)
    place(s, ["a", "b"])
    assert place(s, []) == ([], [])
    assert place(s, ["b"]) == ([1], [0])
    assert s.id_of("a") == 0 and s.id_of("never") == -1


def test_more_agents_than_slots_is_refused():
    with pytest.raises(ValueError, match="3 agents for 2 slots"):
        AgentSlots(2).place(["a", "b", "c"])
