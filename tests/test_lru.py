"""The bounded least-recently-used caches of the planner (planner_service/core/lru.py):
their order and bound against a list model of an LRU, and concurrent use by threads."""

from __future__ import annotations

import random
import threading
from collections import OrderedDict

from planner_service.core.lru import remember, touch


def test_remember_and_touch_follow_a_list_model_of_an_lru() -> None:
    rng = random.Random(7)
    cache: OrderedDict[int, int] = OrderedDict()
    model: list[int] = []  # keys, oldest first
    size = 5
    for step in range(2000):
        key = rng.randrange(12)
        if key in cache and rng.random() < 0.5:
            touch(cache, key)
            model.remove(key)
            model.append(key)
        else:
            assert remember(cache, key, step, size) == step
            if key not in model:  # an overwritten key keeps its place, as in a dict
                model.append(key)
            del model[: max(0, len(model) - size)]
        assert list(cache) == model and len(cache) <= size
        assert all(cache[k] <= step for k in cache)


def test_touching_a_key_another_thread_dropped_is_no_error() -> None:
    cache: OrderedDict[str, int] = OrderedDict()
    touch(cache, "gone")
    assert cache == OrderedDict()


def test_threads_sharing_a_cache_keep_it_bounded_and_raise_nothing() -> None:
    cache: OrderedDict[int, int] = OrderedDict()
    errors: list[BaseException] = []

    def work(seed: int) -> None:
        rng = random.Random(seed)
        try:
            for _ in range(20000):
                key = rng.randrange(40)
                if rng.random() < 0.5:
                    touch(cache, key)
                else:
                    remember(cache, key, seed, 8)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(s,)) for s in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(cache) <= 8
