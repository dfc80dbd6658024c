import asyncio

import pytest

from edge.sources import DropOldestQueue, QueueClosed


def test_drop_oldest_counts() -> None:
    q: DropOldestQueue[int] = DropOldestQueue(3)
    dropped = [q.put_nowait(i) for i in range(5)]
    assert dropped == [False, False, False, True, True]
    assert q.drops == 2
    assert [q.get_nowait() for _ in range(3)] == [2, 3, 4]
    assert q.get_nowait() is None


def test_push_front_keeps_order() -> None:
    q: DropOldestQueue[int] = DropOldestQueue(4)
    q.put_nowait(3)
    q.push_front([1, 2])
    assert [q.get_nowait() for _ in range(3)] == [1, 2, 3]


def test_get_waits_then_close_drains_and_raises() -> None:
    async def main() -> list[int]:
        q: DropOldestQueue[int] = DropOldestQueue(10)
        got: list[int] = []

        async def consumer() -> None:
            with pytest.raises(QueueClosed):
                while True:
                    got.append(await q.get())

        task = asyncio.create_task(consumer())
        await asyncio.sleep(0)
        q.put_nowait(1)
        await asyncio.sleep(0)
        q.put_nowait(2)
        q.close()
        await task
        assert q.put_nowait(3) is True  # after close: discarded and counted
        assert q.drops == 1
        return got

    assert asyncio.run(main()) == [1, 2]


def test_close_with_custom_exception() -> None:
    async def main() -> None:
        q: DropOldestQueue[int] = DropOldestQueue(1)
        q.close(RuntimeError("gone"))
        with pytest.raises(RuntimeError, match="gone"):
            await q.get()

    asyncio.run(main())


def test_bad_size() -> None:
    with pytest.raises(ValueError, match="maxsize"):
        DropOldestQueue(0)
