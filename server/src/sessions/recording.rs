//! A game's recording for its replay, bounded whatever the game's length, and its snapshot.

use proto::snapshot::RecordingSnapshot;

/// A game's recording: `[x, y, heading, active]` per slot and frame, in f32 (enough for a
/// replay; a 60 s game of three players is 290 KB). Kept in blocks of [`Recording::BLOCK`]
/// frames rather than one growing vector: a vector that doubles into hundreds of kilobytes
/// takes fresh memory each time (the kernel zeroing a huge page for it), which at 1000
/// sessions was 6% of the server's CPU; blocks of a few kilobytes are reused as games end.
///
/// A recording holds at most `max_points` player-frames: when a long game fills it, every
/// other frame is dropped and from then on only every `stride`-th step is recorded (the
/// replay's step is `dt x stride`), so what a game stores is bounded whatever its length. The
/// last frame is always kept.
#[derive(Debug, Default)]
pub struct Recording {
    blocks: Vec<Vec<[f32; 4]>>,
    /// Players per frame.
    slots: usize,
    /// Frames kept at most (`max_points / slots`, at least 2).
    max_frames: usize,
    frames: usize,
    /// Steps between two recorded frames, and steps offered since the last recorded one.
    stride: usize,
    skipped: usize,
    /// The newest frame offered and not recorded (the game's end must be in the replay).
    pending: Vec<[f32; 4]>,
    /// Ticks from which the game went on again after a crash (its last checkpoint's).
    rewinds: Vec<u64>,
    /// Changes whenever the kept frames are renumbered (a new recording, a halving): frames a
    /// checkpoint wrote under another generation are not these.
    generation: u64,
}

/// Generations of recordings, unique within the process.
static GENERATIONS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

fn next_generation() -> u64 {
    GENERATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

impl Recording {
    /// Frames per block.
    const BLOCK: usize = 256;

    /// The most bytes the recording of a game of `slots` players and at most `steps` steps
    /// holds with `max_points` player-frames (its blocks, each of [`Self::BLOCK`] frames, are
    /// never more than full), and the game's record that its ending hands to the storage
    /// writer (a frame as a row per slot), which lives until it is committed.
    pub fn max_bytes(slots: usize, max_points: usize, steps: u64) -> u64 {
        let slots = slots.max(1) as u64;
        let max_frames = (max_points as u64 / slots).max(2);
        let frames = (steps + 1).min(max_frames);
        let row = std::mem::size_of::<[f32; 4]>() as u64 * slots;
        let held = frames.div_ceil(Self::BLOCK as u64) * Self::BLOCK as u64 * row;
        let record = frames * (std::mem::size_of::<Vec<[f32; 4]>>() as u64 + row);
        held + record
    }

    pub fn new(slots: usize, max_points: usize) -> Self {
        Self {
            blocks: Vec::new(),
            slots,
            max_frames: (max_points / slots.max(1)).max(2),
            frames: 0,
            stride: 1,
            skipped: 0,
            pending: Vec::new(),
            rewinds: Vec::new(),
            generation: next_generation(),
        }
    }

    /// The recording as a value.
    pub fn snapshot(&self) -> RecordingSnapshot {
        self.snapshot_from(0)
    }

    /// The recording as a value with only its frames from `first` on (a checkpoint's, when the
    /// store holds the others).
    pub fn snapshot_from(&self, first: usize) -> RecordingSnapshot {
        let slots = self.slots.max(1);
        RecordingSnapshot {
            rows: self
                .blocks
                .iter()
                .flatten()
                .skip(first * slots)
                .copied()
                .collect(),
            stride: self.stride,
            skipped: self.skipped,
            pending: self.pending.clone(),
            rewinds: self.rewinds.clone(),
        }
    }

    /// Which frames these are (see `generation`), and how many are kept.
    pub fn written_mark(&self) -> (u64, usize) {
        (self.generation, self.frames)
    }

    /// The recording `s` describes, of a game of `slots` players bounded by `max_points`.
    pub fn restore(slots: usize, max_points: usize, s: &RecordingSnapshot) -> Result<Self, String> {
        let slots1 = slots.max(1);
        if !s.rows.len().is_multiple_of(slots1)
            || !(s.pending.is_empty() || s.pending.len() == slots)
        {
            return Err(format!("the recording's rows do not fit {slots} players"));
        }
        if s.stride == 0 || !s.stride.is_power_of_two() || s.skipped >= s.stride {
            return Err(format!(
                "the recording's stride {} and skipped {} are not a recording's",
                s.stride, s.skipped
            ));
        }
        let mut r = Self::new(slots, max_points);
        if s.rows.len() / slots1 > r.max_frames {
            return Err("the recording holds more frames than its bound".into());
        }
        for frame in s.rows.chunks(slots1) {
            r.push(frame.iter().copied());
        }
        r.stride = s.stride;
        r.skipped = s.skipped;
        r.pending.clone_from(&s.pending);
        r.rewinds.clone_from(&s.rewinds);
        Ok(r)
    }

    /// Marks that the game went on again from `tick` (a crash's rewind to its checkpoint).
    pub fn rewound(&mut self, tick: u64) {
        self.rewinds.push(tick);
    }

    /// Ticks the game went on again from after a crash.
    pub fn rewinds(&self) -> &[u64] {
        &self.rewinds
    }

    /// Offers one frame (a row per slot): recorded when it falls on the stride.
    pub fn frame(&mut self, rows: impl ExactSizeIterator<Item = [f32; 4]>) {
        debug_assert_eq!(rows.len(), self.slots);
        if self.frames > 0 && self.skipped + 1 < self.stride {
            self.skipped += 1;
            self.pending.clear();
            self.pending.extend(rows);
            return;
        }
        self.skipped = 0;
        self.pending.clear();
        self.push(rows);
        if self.frames >= self.max_frames {
            self.halve();
        }
    }

    fn push(&mut self, rows: impl ExactSizeIterator<Item = [f32; 4]>) {
        let cap = Self::BLOCK * self.slots;
        match self.blocks.last_mut() {
            Some(b) if b.len() + rows.len() <= cap => b.extend(rows),
            _ => {
                let mut b = Vec::with_capacity(cap.max(rows.len()));
                b.extend(rows);
                self.blocks.push(b);
            }
        }
        self.frames += 1;
    }

    /// Keeps every other frame (the first among them) and doubles the stride. When the newest
    /// frame is among those dropped, it waits as the pending last frame, and the next frame is
    /// recorded one old stride later, so that the frames stay evenly spaced.
    fn halve(&mut self) {
        let slots = self.slots.max(1);
        let all: Vec<[f32; 4]> = self.blocks.iter().flatten().copied().collect();
        let dropped_newest = self.frames.is_multiple_of(2);
        if dropped_newest {
            self.pending = all[all.len() - slots..].to_vec();
        }
        self.blocks.clear();
        self.frames = 0;
        for frame in all.chunks(slots).step_by(2) {
            self.push(frame.iter().copied());
        }
        self.skipped = if dropped_newest { self.stride } else { 0 };
        self.stride *= 2;
        self.generation = next_generation();
    }

    pub fn clear(&mut self) {
        self.blocks.clear();
        self.frames = 0;
        self.stride = 1;
        self.skipped = 0;
        self.pending.clear();
        self.rewinds.clear();
        self.generation = next_generation();
    }

    /// Steps of the game between two frames of [`Recording::frames`].
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// The frames, each a row per slot (the last offered frame last).
    pub fn frames(&self) -> Vec<Vec<[f32; 4]>> {
        let mut out: Vec<Vec<[f32; 4]>> = self
            .blocks
            .iter()
            .flat_map(|b| b.chunks(self.slots.max(1)))
            .map(<[[f32; 4]]>::to_vec)
            .collect();
        if !self.pending.is_empty() {
            out.push(self.pending.clone());
        }
        out
    }

    /// An empty recording of the same game, this one moved out.
    pub fn take(&mut self) -> Self {
        let fresh = Self::new(self.slots, self.max_frames * self.slots);
        std::mem::replace(self, fresh)
    }
}

#[cfg(test)]
mod tests {
    use super::Recording;
    use proto::snapshot::RecordingSnapshot;

    /// Frames come back whole and in order across blocks, and a taken recording starts afresh.
    #[test]
    fn a_recording_keeps_every_frame_across_blocks() {
        let mut r = Recording::new(3, 60_000);
        let n = 2 * Recording::BLOCK + 7;
        for k in 0..n {
            r.frame((0..3).map(|s| [k as f32, s as f32, 0.0, 1.0]));
        }
        let frames = r.take().frames();
        assert_eq!(frames.len(), n);
        for (k, f) in frames.iter().enumerate() {
            let want: Vec<_> = (0..3).map(|s| [k as f32, s as f32, 0.0, 1.0]).collect();
            assert_eq!(f, &want, "frame {k}");
        }
        assert!(r.frames().is_empty());
    }

    /// A game longer than the recording's bound is kept at a coarser step: never more than the
    /// bound, evenly spaced, the first and the last frame always there.
    #[test]
    fn a_long_game_is_recorded_at_a_coarser_step_within_the_bound() {
        let slots = 16;
        let max_points = 16 * 1000;
        let mut r = Recording::new(slots, max_points);
        // 10^5 steps (the probe's 16-player game) plus the start frame.
        let n = 100_001;
        for k in 0..n {
            r.frame((0..slots).map(|s| [k as f32, s as f32, 0.0, 1.0]));
        }
        let stride = r.stride();
        let frames = r.frames();
        assert!(
            frames.len() * slots <= max_points + slots,
            "{}",
            frames.len()
        );
        assert!(frames.len() >= 1000 / 2, "at least half the bound is used");
        // Kept frames are every stride-th step from the first, then the last step.
        let (last, kept) = frames.split_last().unwrap();
        for (i, f) in kept.iter().enumerate() {
            assert_eq!(f[0][0], (i * stride) as f32, "frame {i}, stride {stride}");
            assert_eq!(f.len(), slots);
        }
        assert_eq!(last[0][0], (n - 1) as f32);
        // 100,001 steps in at most 1000 frames: a stride of 128 (a power of two).
        assert_eq!(stride, 128);
        // A game within the bound keeps every step.
        let mut short = Recording::new(3, 60_000);
        for k in 0..6001 {
            short.frame((0..3).map(|s| [k as f32, s as f32, 0.0, 1.0]));
        }
        assert_eq!((short.stride(), short.frames().len()), (1, 6001));
    }

    /// A recording restored from its snapshot goes on as the original would have, across a
    /// halving; a snapshot that is not a recording's is refused.
    #[test]
    fn a_recording_restores_and_goes_on_as_before() {
        let mut a = Recording::new(2, 100);
        for k in 0..77 {
            a.frame((0..2).map(|s| [k as f32, s as f32, 0.0, 1.0]));
        }
        a.rewound(40);
        let mut b = Recording::restore(2, 100, &a.snapshot()).unwrap();
        for k in 77..300 {
            a.frame((0..2).map(|s| [k as f32, s as f32, 0.0, 1.0]));
            b.frame((0..2).map(|s| [k as f32, s as f32, 0.0, 1.0]));
        }
        assert_eq!(a.snapshot(), b.snapshot());
        assert_eq!((b.frames(), b.stride()), (a.frames(), a.stride()));
        assert_eq!(b.rewinds(), &[40]);
        let bad = RecordingSnapshot {
            stride: 3,
            ..a.snapshot()
        };
        assert!(Recording::restore(2, 100, &bad).is_err());
        let odd = RecordingSnapshot {
            rows: vec![[0.0; 4]; 3],
            ..a.snapshot()
        };
        assert!(Recording::restore(2, 100, &odd).is_err());
    }
}
