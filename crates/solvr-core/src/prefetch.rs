//! Two stages of a per-frame pipeline overlapped on one machine: while the consumer works on
//! frame i, a helper thread already produces frame i + 1. On two cores, stereo depth and fusion
//! each leave a core idle part of the time (serial sections, the tail of a parallel loop), and
//! overlapping them fills those gaps; the results do not change, only the wall time.

use crate::{Result, invalid};
use std::sync::mpsc;

/// Runs `produce(i)` for i = 0, 1, … on a helper thread, at most two items ahead, and hands
/// `consume` a `next` callback that returns them; `consume` must ask for 0, 1, 2, … in order
/// (anything else is an error). A producer error reaches `consume` at its index, and the
/// producer stops there. When `consume` returns early the producer stops after its current item.
pub fn prefetch<T, R>(
    n: usize,
    produce: impl Fn(usize) -> Result<T> + Sync,
    consume: impl FnOnce(&mut dyn FnMut(usize) -> Result<T>) -> Result<R>,
) -> Result<R>
where
    T: Send,
{
    std::thread::scope(|scope| {
        let (tx, rx) = mpsc::sync_channel::<(usize, Result<T>)>(1);
        let produce = &produce;
        scope.spawn(move || {
            for i in 0..n {
                let item = produce(i);
                let failed = item.is_err();
                if tx.send((i, item)).is_err() || failed {
                    break;
                }
            }
        });
        let mut next = move |i: usize| -> Result<T> {
            match rx.recv() {
                Ok((j, item)) if j == i => item,
                Ok((j, _)) => invalid!("pipeline: frame {i} was asked for, frame {j} came next"),
                Err(_) => invalid!("pipeline: frame {i} was asked for after the last of {n}"),
            }
        };
        // `next` (and with it the receiver) is dropped when `consume` returns, which unblocks a
        // producer waiting to send before the scope joins it.
        consume(&mut next)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn items_arrive_in_order_and_errors_stop_the_producer() {
        let sum = prefetch(
            50,
            |i| Ok(i * i),
            |next| (0..50).map(next).sum::<Result<usize>>(),
        )
        .unwrap();
        assert_eq!(sum, (0..50).map(|i| i * i).sum::<usize>());

        let produced = std::sync::atomic::AtomicUsize::new(0);
        let err = prefetch(
            100,
            |i| {
                produced.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                if i == 3 {
                    invalid!("frame 3 is broken");
                }
                Ok(i)
            },
            |next| (0..100).map(next).collect::<Result<Vec<_>>>(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("frame 3 is broken"), "{err}");
        assert_eq!(produced.load(std::sync::atomic::Ordering::SeqCst), 4);

        let err = prefetch(5, Ok, |next| next(1)).unwrap_err();
        assert!(err.to_string().contains("frame 1 was asked for"), "{err}");
        // An early return leaves the producer blocked on a full channel; it must still end.
        assert_eq!(prefetch(1000, Ok, |next| next(0)).unwrap(), 0);
    }
}
