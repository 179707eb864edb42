"""What room the robot is in: `Estimate.label` is the winning place's own label where its frames
agree on it (its region's where they are split or unlabelled); `Estimate.region_label` the
semantic winner's (docs/lifelong.md)."""

import numpy as np

from topomem import Memory

_W = np.random.Generator(np.random.PCG64(11)).normal(0.0, 1.5, (2, 24))


def view(x, y):
    return np.cos(np.array([x, y]) @ _W)


def corridor_with_rooms(laps=3):
    """Laps along y = 0 from x = 0 to 12: a door line every 3 m, the rooms named a, b, c, d."""
    xs = np.arange(0.0, 12.0, 0.06)
    labels = [("a", "b", "c", "d")[min(int(x // 3), 3)] for x in xs]
    return [(x, lab) for _ in range(laps) for x, lab in zip(xs, labels)]


def test_place_label_answers_what_room_and_region_label_stays_the_smn():
    mem = Memory(seed=0)
    frames = corridor_with_rooms()
    for i, (x, lab) in enumerate(frames):
        mem.observe(view(x, 0.0), (x, 0.0), heading=0.0, label=lab, time=0.2 * i)
    mem.reset_context()
    ok_place = ok_region = 0
    differ = 0
    for x, lab in frames[: len(frames) // 3]:
        est = mem.localize(view(x, 0.0), (x, 0.0), heading=0.0)
        row = np.sort(mem.episodic.labels_[mem.episodic.slot(est.episodic_node)])[::-1]
        agreed = row[0] - row[1] >= mem.params.label_margin * row[0]
        assert est.label == (mem.place_label(est.episodic_node) if agreed else mem.region_label(est.episodic_node))
        assert est.region_label == mem.region_label(est.episodic_node)
        ok_place += est.label == lab
        ok_region += est.region_label == lab
        differ += est.label != est.region_label
    n = len(frames) // 3
    assert differ > 0  # regions straddle the door lines somewhere
    assert ok_place > ok_region and ok_place / n >= 0.95, (ok_place / n, ok_region / n)


def kitchen_then_hall():
    """A 3 m corridor, its first half labelled kitchen and the rest hall; the estimate at 2.5 m."""
    mem = Memory(seed=0)
    xs = np.arange(0.0, 3.0, 0.06)
    for i, x in enumerate(xs):
        mem.observe(view(x, 0.0), (x, 0.0), heading=0.0, label="kitchen" if x < 1.5 else "hall", time=0.2 * i)
    mem.reset_context()
    return mem, mem.localize(view(2.5, 0.0), (2.5, 0.0), heading=0.0)


def test_a_place_without_labelled_frames_takes_its_regions_label():
    mem, est = kitchen_then_hall()
    assert est.label == "hall"
    # the same place, as if none of the frames it won had been labelled (no label counts)
    mem.episodic.labels_[mem.episodic.slot(est.episodic_node)] = 0.0
    assert mem.place_label(est.episodic_node) is None
    mem.reset_context()
    again = mem.localize(view(2.5, 0.0), (2.5, 0.0), heading=0.0)
    assert again.episodic_node == est.episodic_node
    assert again.label == again.region_label == mem.region_label(est.episodic_node) is not None


def test_a_room_put_to_a_new_use_is_relearned_by_its_places():
    """The same look under a new name: the labelled frames outvote the old ones (Eq. 19-21), as
    long as replay does not keep voting for a place's old argmax (it feeds that to the SMN only)."""
    mem = Memory(seed=0)
    xs = np.arange(0.0, 3.0, 0.06)
    t = 0.0
    last = []
    for lap in range(6):
        name = "printer" if lap < 2 else "kitchen"
        last = []
        for x in xs:
            last.append(mem.observe(view(x, 0.0), (x, 0.0), heading=0.0, label=name, time=t))
            t += 0.2
    # two laps as the printer room, four as the kitchen: the places now say kitchen
    assert np.mean([mem.place_label(e.episodic_node) == "kitchen" for e in last]) >= 0.95
    assert np.mean([e.label == "kitchen" for e in last]) >= 0.8
    counts = mem.episodic.labels_[mem.episodic.live_slots()]
    k, p = mem.labels_.index("kitchen"), mem.labels_.index("printer")
    # the counts are the frames' votes: no place holds more printer votes than two laps gave it
    assert counts[:, p].max() <= 2 * len(xs)
    assert np.all(counts[:, k] >= counts[:, p])


def test_a_place_split_between_two_names_defers_to_its_region():
    mem, est = kitchen_then_hall()
    ep = mem.episodic
    slot = ep.slot(est.episodic_node)
    k, h = mem.labels_.index("kitchen"), mem.labels_.index("hall")
    for counts, expect in (((0.0, 9.0), "hall"), ((1.0, 9.0), "hall"), ((9.0, 0.5), "kitchen"),
                           ((5.0, 6.0), None), ((6.0, 5.0), None)):
        ep.labels_[slot, [k, h]] = counts
        mem.reset_context()
        e = mem.localize(view(2.5, 0.0), (2.5, 0.0), heading=0.0)
        assert e.episodic_node == est.episodic_node
        # a clear majority names the room; a split place (lead < 80 %) takes its region's label
        assert e.label == (expect if expect is not None else e.region_label), (counts, e.label, e.region_label)


def _label_params(rho_label, forget=False, **kw):
    import dataclasses

    from topomem import MemoryParams
    from topomem.params import ForgetParams

    base = MemoryParams()
    return dataclasses.replace(base, episodic=dataclasses.replace(base.episodic, rho_label=rho_label),
                               forget=ForgetParams(enabled=forget, **kw))


def test_the_epmn_label_test_ends_places_at_door_lines():
    """LayerParams.rho_label: a labelled frame whose winner names another room makes a place of
    its own. With it, from the second lap on no place has frames of two rooms and every frame's
    estimate is its room; without it (the SPEC), places straddle the door lines."""
    frames = corridor_with_rooms(laps=4)
    n = len(frames) // 4
    split, right = {}, {}
    for rho in (0.0, 1.0):
        mem = Memory(_label_params(rho), seed=0)
        ests = [mem.observe(view(x, 0.0), (x, 0.0), heading=0.0, label=lab, time=0.2 * i)
                for i, (x, lab) in enumerate(frames)]
        right[rho] = np.mean([e.label == lab for e, (_, lab) in zip(ests[n:], frames[n:])])
        rows = mem.episodic.labels_[mem.episodic.live_slots()]
        split[rho] = int(np.sum((rows > 0).sum(1) > 1))
        if rho:
            assert mem.episodic.n_nodes <= 1.1 * n, "the label test must not double the map"
    assert split[0.0] > 0 and right[0.0] < 1.0
    assert split[1.0] == 0 and right[1.0] == 1.0, (split, right)


def test_a_renamed_room_gets_places_of_its_new_name_and_loses_the_old_ones():
    """The room keeps its look under a new name. With the label test and forgetting, the first
    lap under the new name is named right on >= 90 % of its frames, the places of the old name
    are forgotten as the frames contradict them, and the map keeps its size."""
    mem = Memory(_label_params(1.0, forget=True), seed=0)
    xs = np.arange(0.0, 3.0, 0.06)
    t = 0.0
    laps = []
    for lap in range(4):
        name = "printer" if lap < 2 else "kitchen"
        laps.append([])
        for x in xs:
            laps[-1].append(mem.observe(view(x, 0.0), (x, 0.0), heading=0.0, label=name, time=t))
            t += 0.2
        if lap == 1:
            before = mem.episodic.n_nodes
    first = np.mean([e.label == "kitchen" for e in laps[2]])
    assert first >= 0.9, first
    assert all(e.label == "kitchen" for e in laps[3])
    names = {mem.place_label(int(i)) for i in mem.place_ids()}
    assert names == {"kitchen"}, names
    assert mem.episodic.n_nodes <= 1.2 * before and mem.forgetting.n_forgotten_ >= 0.5 * before
    mem.check_consistency()


def _drive_through_a_door(blocked_before_door=False):
    """One drive along y = 0 from room a (x < 3) into room b, label test and forgetting on. The
    place the robot stands on at the door line is contradicted by the first frame of b and
    removed. Returns the memory, that place's id and the id of the place the robot came from."""
    mem = Memory(_label_params(1.0, forget=True), seed=0)
    xs = np.arange(0.0, 6.0, 0.06)
    door, came_from = None, None
    for i, x in enumerate(xs):
        if x >= 3 and door is None:
            door = mem.last_place()
            came_from = int(next(iter(mem.episodic.links_to_[mem.episodic.slot(door)])))
            came_from = int(mem.episodic.ids_[came_from])
            if blocked_before_door:  # as if the robot had found a wall between the two
                mem.forgetting.blocked_.add((min(door, came_from), max(door, came_from)))
        mem.observe(view(x, 0.0), (x, 0.0), heading=0.0, label="a" if x < 3 else "b", time=0.2 * i)
    return mem, door, came_from


def test_a_contradicted_place_hands_its_links_to_the_place_made_for_the_frame():
    """Places on a route driven once are joined by the drive's links, one after the other; the
    door line's place, contradicted and removed, was the only link between the rooms. The place
    made for the frame takes its edges and driven links, so a route along driven links still
    leads back into room a (without that: no route, the map in two parts)."""
    import math

    import networkx as nx

    from topomem.nav.planner import place_graph, plan

    mem, door, came_from = _drive_through_a_door()
    assert door not in set(mem.place_ids().tolist()), "the door line's place is forgotten"
    assert mem.forgetting.n_forgotten_ >= 1
    assert nx.is_connected(place_graph(mem, math.inf)), "the driven links keep the map in one part"
    route = plan(mem, "a", start=mem.last_place(), undriven_penalty=math.inf)
    assert route.ok, route.reason
    assert came_from in route.path and all(a["driven"] for a in route.actions)
    # the place that took the door's part: driven into from where the robot came, as far as the door was
    taker = route.path[route.path.index(came_from) - 1]
    assert mem.place_label(taker) == "b" and mem.place_label(came_from) == "a"
    link = mem.link(came_from, taker)
    assert link is not None and link["count"] == 1 and 0.0 < link["distance_m"] < 0.3
    assert mem.link(taker, taker) is None
    mem.check_consistency()


def test_the_hand_over_keeps_a_way_found_blocked_closed(tmp_path):
    """A pair the robot found blocked is not handed over: the new place gets no edge or link to
    the place behind the wall. The links handed over are saved and loaded as any link."""
    from topomem.nav.planner import plan

    mem, door, came_from = _drive_through_a_door(blocked_before_door=True)
    assert door not in set(mem.place_ids().tolist())
    route = plan(mem, "a", start=mem.last_place())
    assert route.ok and came_from not in route.path[:2], "the way handed over does not cross the wall"
    src = mem.episodic.slot(came_from)
    assert all(mem.place_label(int(mem.episodic.ids_[n])) != "b" for n in mem.episodic.links_from_.get(src, ())), \
        "no driven link from behind the wall into room b"
    # and the memory of the first drive (no wall) saves and loads its handed-over links
    mem2, _, _ = _drive_through_a_door()
    mem2.save(tmp_path / "m.topomem")
    back = Memory.load(tmp_path / "m.topomem")
    assert np.array_equal(back.links(), mem2.links())
    for a, b in mem2.links().tolist():
        assert back.link(a, b) == mem2.link(a, b)
