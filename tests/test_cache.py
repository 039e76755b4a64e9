"""recon.cache.Cache, the one cache facility: least recently used evicted past the bound, the newest kept."""

from recon.cache import Cache


def test_evicts_least_recently_used_by_weight_and_calls_on_evict():
    gone = []
    c = Cache(10, size=len, on_evict=gone.append)
    made = []

    def make(v):
        return lambda: made.append(v) or v

    assert c.get("a", make("xxxx")) == "xxxx" and c.get("b", make("yyyy")) == "yyyy"
    assert c.get("a", make("zzzz")) == "xxxx" and made == ["xxxx", "yyyy"]  # a hit makes nothing
    c.get("c", make("wwww"))  # 12 > 10: the least recently used ("b") goes
    assert "b" not in c and "a" in c and gone == ["yyyy"]
    c.get("d", make("v" * 50))  # heavier than the bound alone: kept, everything older goes
    assert len(c) == 1 and "d" in c and gone == ["yyyy", "xxxx", "wwww"]
    c.clear()
    assert len(c) == 0 and gone[-1] == "v" * 50


def test_shared_folder_saves_then_loads_instead_of_making(tmp_path):
    """A parent's entries, saved under shared_folder(save=True), are loaded by another cache's misses (make
    not called); without the folder, for another key or from a damaged file the entry is made."""
    from recon.cache import shared_folder

    parent, worker, plain = Cache(4, shared="t"), Cache(4, shared="t"), Cache(4)
    with shared_folder(tmp_path, save=True):
        assert parent.get(("k", 1.5), lambda: [1, 2]) == [1, 2]
        plain.get("p", lambda: "not shared")
    files = sorted(p.name for p in tmp_path.iterdir())
    assert len(files) == 1 and files[0].startswith("t-") and files[0].endswith(".pickle")  # whole, no .tmp left

    def fail():
        raise AssertionError("made, not loaded")

    with shared_folder(tmp_path):
        assert worker.get(("k", 1.5), fail) == [1, 2]
        assert worker.get(("k", 2.5), lambda: "made") == "made"  # another key: made, and not saved
    assert len(list(tmp_path.iterdir())) == 1
    assert Cache(4, shared="t").get(("k", 1.5), lambda: "made") == "made"  # no folder in effect
    (tmp_path / files[0]).write_bytes(b"\x80\x05garbage")
    with shared_folder(tmp_path):
        assert Cache(4, shared="t").get(("k", 1.5), lambda: "made") == "made"
