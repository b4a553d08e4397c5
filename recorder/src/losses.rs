//! What the recorder lost, apart from what was never published (issue 23).
//!
//! A `seq` gap alone cannot tell the two apart: a cycle the controller skipped (a host stall)
//! leaves the same hole in `torque_cmd` as a sample the recorder's full buffer discarded. So
//! every publisher counts what it publishes, and each sample carries that count
//! ([`delta_ipc::PublishedCount`]: the `published` field of `sensor`, `torque_cmd`,
//! `controller_state` and `supervisor_state`, `gate_seq` + 1 on `torque`, `seq` + 1 on
//! `events`). Per topic:
//!
//! - **lost** = samples published but not received: the jumps in that count, from 1 (the
//!   recorder subscribes before the stack starts, so it is owed every sample from the first);
//! - **never published** = the `seq` values missing (cycles between the first and the last
//!   sample without one) that no lost sample explains: `seq gaps - lost`, at least 0. Exact on
//!   the topics with one sample per cycle (sensor, torque_cmd, controller_state); on `torque`
//!   and `supervisor_state`, where a safe stop publishes several samples of one cycle, a lower
//!   bound; on `events` (one `seq` per event) always 0.
//!
//! Only the stack's own writer of a topic is counted (the publisher of the node
//! `<instance>.<role>`, [`delta_ipc::PublisherIdentity::owns`], asked once per new origin):
//! samples from anyone else (a rogue let through by a test setting) are recorded but counted
//! apart as `foreign`, so that its made-up counters and `seq`s cannot hide or fake a loss.
//! A loss after the last sample received is not seen (nothing later carries its count).

use delta_ipc::{PublishedCount, PublisherId, SeqTracker};

/// The counters of one topic.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TopicLosses {
    /// `seq` of the stack's writer's samples (its gaps: every missing cycle).
    seq: SeqTracker,
    /// The stack's writer (`None`: not seen yet).
    writer: Option<PublisherId>,
    /// Its last count.
    last_count: u64,
    /// Origins seen that are not the writer.
    others: Vec<PublisherId>,
    /// Samples received from the writer.
    pub received: u64,
    /// Samples the writer published that never arrived (jumps in its count).
    pub lost: u64,
    /// Samples received from other publishers (recorded, not counted above).
    pub foreign: u64,
}

impl TopicLosses {
    /// Counts one received sample from `origin`; `is_writer` says (when asked, once per new
    /// origin) whether it is the stack's writer of the topic. Returns whether it is.
    pub fn observe<T: PublishedCount>(
        &mut self,
        origin: PublisherId,
        seq: u64,
        sample: &T,
        is_writer: impl FnOnce() -> bool,
    ) -> bool {
        let writer = match self.writer {
            Some(w) => w == origin,
            None if self.others.contains(&origin) => false,
            None => {
                if is_writer() {
                    self.writer = Some(origin);
                    true
                } else {
                    self.others.push(origin);
                    false
                }
            }
        };
        if !writer {
            self.foreign += 1;
            return false;
        }
        self.received += 1;
        self.seq.observe(seq);
        let count = sample.published();
        if count > self.last_count {
            self.lost += count - self.last_count - 1;
            self.last_count = count;
        }
        true
    }

    /// Cycles with no sample that no loss explains: `seq` gaps minus lost, at least 0.
    pub fn never_published(&self) -> u64 {
        self.seq.dropped.saturating_sub(self.lost)
    }

    /// All missing `seq` values (lost or never published).
    pub fn seq_gaps(&self) -> u64 {
        self.seq.dropped
    }
}

/// The recorder's one-line account (its exit line, and `supervisor run`'s summary):
/// `N lost (published but not recorded), M never published (cycles the stack missed or
/// skipped)`, plus the foreign samples when there were any.
pub fn summary_line(lost: &[u64], never_published: &[u64], foreign: &[u64]) -> String {
    let lost: u64 = lost.iter().sum();
    let never: u64 = never_published.iter().sum();
    let foreign: u64 = foreign.iter().sum();
    let mut s = format!(
        "{lost} lost (published but not recorded), {never} never published (cycles the stack \
         missed or skipped)"
    );
    if foreign > 0 {
        s += &format!(", {foreign} from other publishers (recorded, not counted)");
    }
    s
}

/// `(lost, never published)` of one of the stack's topics in a log, from its records alone
/// (`recorder report`), as the records come: `observe` each `(seq, published count)`, then
/// [`RecordLosses::split`]; `None` once a record carries no count (a log of a build before
/// issue 23). Lost = the highest count minus the records counted: the publisher numbered every
/// sample from 1, so whatever order the records come in (a split run's old file takes a late
/// record of its cycles after the new file has taken newer ones), what is missing is what was
/// lost.
#[derive(Debug, Clone, Default)]
pub struct RecordLosses {
    seqs: Option<SeqTracker>,
    max_count: u64,
    counted: u64,
    uncounted: bool,
}

impl RecordLosses {
    /// One record: its `seq` and its publisher's count (`None`: not counted).
    pub fn observe(&mut self, seq: u64, count: Option<u64>) {
        let Some(count) = count else {
            self.uncounted = true;
            return;
        };
        self.seqs
            .get_or_insert_with(|| SeqTracker::expecting(0))
            .observe(seq);
        self.max_count = self.max_count.max(count);
        self.counted += 1;
    }

    /// `(lost, never published)`, or `None` for records without counts.
    pub fn split(&self) -> Option<(u64, u64)> {
        if self.uncounted {
            return None;
        }
        let lost = self.max_count.saturating_sub(self.counted);
        let gaps = self.seqs.as_ref().map_or(0, |s| s.dropped);
        Some((lost, gaps.saturating_sub(lost)))
    }
}

/// `seq` gaps and count gaps of a topic in a log, from its records alone: `(lost,
/// never_published)`, or `None` when the records carry no count. Records each `(seq,
/// published)` ([`RecordLosses`]).
pub fn from_records(records: impl IntoIterator<Item = (u64, Option<u64>)>) -> Option<(u64, u64)> {
    let mut l = RecordLosses::default();
    records.into_iter().for_each(|(s, c)| l.observe(s, c));
    l.split()
}

#[cfg(test)]
mod tests {
    use super::*;
    use delta_ipc::TorqueCmd;

    const WRITER: PublisherId = PublisherId::from_raw(1);
    const ROGUE: PublisherId = PublisherId::from_raw(2);

    fn cmd(seq: u64, published: u64) -> TorqueCmd {
        TorqueCmd {
            seq,
            published,
            ..TorqueCmd::default()
        }
    }

    fn feed(sut: &mut TopicLosses, samples: &[(u64, u64)]) {
        for &(seq, n) in samples {
            sut.observe(WRITER, seq, &cmd(seq, n), || true);
        }
    }

    #[test]
    fn when_cycles_were_skipped_by_the_publisher_expect_never_published_and_none_lost() {
        let mut sut = TopicLosses::default();
        // Cycles 3 and 4 skipped: seq jumps, the count does not.
        feed(&mut sut, &[(0, 1), (1, 2), (2, 3), (5, 4), (6, 5)]);
        assert_eq!((sut.lost, sut.never_published(), sut.received), (0, 2, 5));
    }

    #[test]
    fn when_samples_were_published_but_not_received_expect_them_lost() {
        let mut sut = TopicLosses::default();
        // Samples of cycles 2 and 3 published (counts 3, 4) and discarded on the way.
        feed(&mut sut, &[(0, 1), (1, 2), (4, 5), (5, 6)]);
        assert_eq!((sut.lost, sut.never_published()), (2, 0));
    }

    #[test]
    fn when_both_happen_expect_each_counted_apart() {
        let mut sut = TopicLosses::default();
        // Lost: cycle 1 (count 2). Never published: cycles 3, 4.
        feed(&mut sut, &[(0, 1), (2, 3), (5, 4)]);
        assert_eq!((sut.lost, sut.never_published()), (1, 2));
    }

    #[test]
    fn when_the_first_samples_were_lost_expect_them_counted_from_one() {
        let mut sut = TopicLosses::default();
        feed(&mut sut, &[(3, 4), (4, 5)]);
        assert_eq!(sut.lost, 3);
    }

    #[test]
    fn when_a_rogue_sends_made_up_counts_expect_them_foreign_and_the_losses_unchanged() {
        let mut sut = TopicLosses::default();
        feed(&mut sut, &[(0, 1), (1, 2)]);
        assert!(!sut.observe(ROGUE, u64::MAX, &cmd(u64::MAX, u64::MAX), || false));
        feed(&mut sut, &[(2, 3)]);
        assert_eq!(
            (sut.lost, sut.never_published(), sut.received, sut.foreign),
            (0, 0, 3, 1)
        );
    }

    #[test]
    fn when_a_log_has_counts_expect_the_same_split_from_its_records() {
        let r = from_records([(0, Some(1)), (2, Some(3)), (5, Some(4))]);
        assert_eq!(r, Some((1, 2)));
        assert_eq!(from_records([(0, None), (1, None)]), None);
    }

    #[test]
    fn when_a_split_run_holds_a_late_record_in_its_old_file_expect_no_loss_from_the_order() {
        // The final state of cycle 4 (count 8) in the old file, read before the new file's
        // states of cycles 5-7 (counts 5-7).
        let r = from_records([
            (0, Some(1)),
            (1, Some(2)),
            (2, Some(3)),
            (3, Some(4)),
            (4, Some(8)),
            (5, Some(5)),
            (6, Some(6)),
            (7, Some(7)),
        ]);
        assert_eq!(r, Some((0, 0)));
    }
}
