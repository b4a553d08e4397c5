//! Counting what was lost on the way: every receiver tracks the `seq` it expects next.

/// Tracks the sequence numbers a receiver sees; a jump forward counts the skipped samples as
/// drops (they were discarded by a full buffer or never sent), a repeat or a step back counts
/// as out of order.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqTracker {
    next: Option<u64>,
    /// Samples skipped (gaps in `seq`), total.
    pub dropped: u64,
    /// Samples that came with a `seq` not after the previous one, total.
    pub out_of_order: u64,
    /// Samples seen, total.
    pub received: u64,
}

impl SeqTracker {
    /// A tracker that expects `first` next (use [`SeqTracker::default`] to accept any start).
    pub fn expecting(first: u64) -> Self {
        Self {
            next: Some(first),
            ..Self::default()
        }
    }

    /// Records `seq`; returns how many samples were skipped just before it.
    pub fn observe(&mut self, seq: u64) -> u64 {
        self.received += 1;
        let skipped = match self.next {
            Some(n) if seq > n => seq - n,
            Some(n) if seq < n => {
                self.out_of_order += 1;
                return 0;
            }
            _ => 0,
        };
        self.dropped += skipped;
        self.next = Some(seq.saturating_add(1));
        skipped
    }

    /// Counts the samples that never came up to (excluding) `end`, at the end of a run.
    pub fn finish(&mut self, end: u64) {
        match self.next {
            Some(n) if end > n => self.dropped += end - n,
            None => self.dropped += end,
            _ => {}
        }
        self.next = Some(end.max(self.next.unwrap_or(0)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_seq_jumps_expect_the_gap_counted() {
        let mut sut = SeqTracker::expecting(0);
        assert_eq!(sut.observe(0), 0);
        assert_eq!(sut.observe(3), 2);
        assert_eq!(sut.dropped, 2);
    }

    #[test]
    fn when_seq_repeats_expect_out_of_order() {
        let mut sut = SeqTracker::expecting(0);
        sut.observe(0);
        sut.observe(0);
        assert_eq!(sut.out_of_order, 1);
        assert_eq!(sut.dropped, 0);
    }

    #[test]
    fn when_run_ends_early_expect_missing_tail_counted() {
        let mut sut = SeqTracker::expecting(0);
        sut.observe(0);
        sut.finish(10);
        assert_eq!(sut.dropped, 9);
    }
}
