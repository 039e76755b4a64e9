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
