from surgvision.mapping.convergence import mnvc, same_classes

A = frozenset({0})
AB = frozenset({0, 7})


def layout(**kw):
    return {int(k[1:]): v for k, v in kw.items()}


def test_scripted_sequence():
    # classes: view 1 {0}, view 2 adds class 1, view 3 class 1 moves, then stable for views 3..15
    l1 = layout(c0=A)
    l2 = layout(c0=A, c1=frozenset({3}))
    l3 = layout(c0=AB, c1=frozenset({5}))
    seq = [l1, l2] + [l3] * 13
    assert mnvc(seq) == 3


def test_growth_of_a_candidate_is_not_a_change():
    assert same_classes(layout(c0=A), layout(c0=AB))
    assert not same_classes(layout(c0=AB), layout(c0=A))
    assert not same_classes(layout(c0=A), layout(c0=A, c1=A))


def test_needs_three_more_views_and_can_fail():
    stable_from_13 = [layout(c0=frozenset({i})) for i in range(12)] + [layout(c0=frozenset({99}))] * 3
    assert mnvc(stable_from_13) is None  # would need 3 views after view 13 but only 2 remain
    stable_from_12 = [layout(c0=frozenset({i})) for i in range(11)] + [layout(c0=frozenset({99}))] * 4
    assert mnvc(stable_from_12) == 12
    assert mnvc([layout(c0=A)] * 15) == 1


def test_change_back_still_counts():
    # a class lost in view 5 and back in view 6: not converged before view 6
    seq = [layout(c0=A)] * 4 + [layout()] + [layout(c0=A)] * 10
    assert mnvc(seq) == 6
