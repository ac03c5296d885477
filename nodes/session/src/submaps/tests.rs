//! Tiling, freezing and reloading, and what a lost tile or a full disk does.

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use uw_nerf::config::{HashGridConfig, TrainConfig};
use uw_nerf::synthetic::{View, views};

use super::*;
use crate::model::Model;

fn small_config() -> uw_nerf::NerfConfig {
    use uw_nerf::NerfConfig;
    NerfConfig {
        grid: HashGridConfig { levels: 4, log2_table_size: 12, max_resolution: 128.0, ..Default::default() },
        train: TrainConfig { samples_per_step: 2048, min_rays_per_step: 64, ..Default::default() },
        ..Default::default()
    }
}

/// Tiles of 10 m with 2 m of overlap from the world's origin; the look point is the camera
/// centre.
pub(crate) fn tiling(max_active_tiles: usize) -> SubmapConfig {
    SubmapConfig { tile_m: 10.0, overlap_m: 2.0, look_distance_m: 0.0, max_active_tiles, origin: Some([0.0, 0.0]) }
}

/// The analytic scene's views, moved so that their cameras sit at `x`, `y`.
pub(crate) fn views_at(n: usize, x: f64, y: f64) -> Vec<View> {
    let mut all = views(n, 24, 18, 1.0);
    let first = all[0].pose.translation.vector;
    for v in &mut all {
        v.pose = Translation3::new(x - first.x, y - first.y, 0.0) * v.pose;
    }
    all
}

/// A model holding `first`, cut into tiles kept in `dir`.
fn open(tiling: SubmapConfig, dir: &Path, first: &View) -> Model {
    let mut trainer = Trainer::new(small_config()).unwrap();
    trainer.add_keyframe_at(KeyframeImage::Rgb8(&first.rgb), first.intrinsics, first.pose, Some(1)).unwrap();
    resume(tiling, dir, trainer)
}

/// A model over `trainer`, cut into tiles kept in `dir`.
fn resume(tiling: SubmapConfig, dir: &Path, trainer: Trainer) -> Model {
    let mut model = Model::new(trainer);
    let problems = model.start_tiles(tiling, BackendChoice::Cpu, dir).unwrap();
    assert!(problems.is_empty(), "{problems:?}");
    model
}

/// `v`'s camera with `rgb` at `pose`, stamped 1.
fn keyframe<'a>(v: &View, rgb: &'a [u8], pose: Isometry3<f64>) -> NewKeyframe<'a> {
    NewKeyframe { rgb, intrinsics: v.intrinsics, pose, stamp_ns: Some(1), pose_variance: None }
}

fn add(model: &mut Model, v: &View) -> (u64, Vec<TileProblem>) {
    model.add_keyframe(keyframe(v, &v.rgb, v.pose)).unwrap()
}

fn train(model: &mut Model, steps: usize) {
    for _ in 0..steps {
        model.trainer_mut().step().unwrap();
    }
}

/// The tile a view at `pose` renders from, and the problems on the way.
fn view(model: &mut Model, pose: &Isometry3<f64>) -> (TileId, Vec<TileProblem>) {
    let view = model.view_trainer(pose).unwrap();
    (view.tile.unwrap(), view.problems)
}

#[test]
fn tiles_hold_their_core_and_the_overlap_around_it() {
    let c = tiling(4);
    let at = |x, y| c.tiles_holding(&Vector3::new(x, y, -2.0)).unwrap();
    let t = |x, y| TileId { x, y };
    assert_eq!(at(5.0, 5.0), vec![t(0, 0)]);
    assert_eq!(at(1.0, 5.0), vec![t(0, 0), t(-1, 0)]);
    assert_eq!(at(8.5, 5.0), vec![t(0, 0), t(1, 0)]);
    assert_eq!(at(-5.0, 9.0), vec![t(-1, 0), t(-1, 1)]);
    assert_eq!(at(-0.5, 5.0), vec![t(-1, 0), t(0, 0)]);
    assert_eq!(at(9.0, 9.5), vec![t(0, 0), t(1, 0), t(0, 1), t(1, 1)]);
    assert_eq!(at(-15.0, 25.0), vec![t(-2, 2)]);
    for (x, y) in [(f64::NAN, 0.0), (0.0, f64::INFINITY), (1e12, 0.0)] {
        assert!(matches!(c.core_tile(&Vector3::new(x, y, 0.0)), Err(SubmapError::OutsideMap(_))));
    }
    // without an origin, the first keyframe looks at the centre of tile (0, 0), and a dive
    // starting at the odometry frame's origin has half a tile and the overlap either way
    let v = &views_at(1, 0.3, -0.2)[0];
    let mut trainer = Trainer::new(small_config()).unwrap();
    trainer.add_keyframe_at(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose, None).unwrap();
    let free = SubmapConfig { origin: None, ..c.clone() };
    let anchored = free.anchored(trainer.keyframes());
    let centre = anchored.centre(t(0, 0));
    assert!((centre[0] - 0.3).abs() < 1e-9 && (centre[1] + 0.2).abs() < 1e-9, "{centre:?}");
    let model = Model::new(trainer);
    let moved = |dx: f64| Translation3::new(dx, 0.0, 0.0) * v.pose;
    assert!(!model.leaves_first_tile(&free, &moved(-6.5)) && !model.leaves_first_tile(&free, &moved(6.5)));
    assert!(model.leaves_first_tile(&free, &moved(-7.5)) && model.leaves_first_tile(&free, &moved(7.5)));
    // the look point is along the optical axis
    let down = Isometry3::from_parts(
        Translation3::new(5.0, 5.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2),
    );
    let c3 = SubmapConfig { look_distance_m: 3.0, ..c.clone() };
    assert!((c3.look_point(&down) - Vector3::new(8.0, 5.0, 0.0)).norm() < 1e-9);
    assert_eq!(TileId::from_file_name(&t(-3, 12).file_name()), Some(t(-3, 12)));
    assert_eq!(TileId::from_file_name("tile_1.uwnerf"), None);
    for bad in [
        SubmapConfig { tile_m: 0.5, ..c.clone() },
        SubmapConfig { overlap_m: 5.0, ..c.clone() },
        SubmapConfig { overlap_m: -1.0, ..c.clone() },
        SubmapConfig { look_distance_m: f64::NAN, ..c.clone() },
        SubmapConfig { max_active_tiles: 0, ..c.clone() },
        SubmapConfig { origin: Some([f64::NAN, 0.0]), ..c.clone() },
    ] {
        assert!(matches!(bad.validate(), Err(SubmapError::Config(_))), "{bad:?}");
    }
}

#[test]
fn a_tile_left_behind_is_frozen_and_comes_back_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let first = views_at(3, 5.0, 5.0);
    let mut tiles = open(tiling(1), dir.path(), &first[0]);
    for v in &first[1..] {
        assert!(add(&mut tiles, v).1.is_empty());
    }
    let home = TileId { x: 0, y: 0 };
    assert_eq!(tiles.tiles().unwrap().current(), home);
    train(&mut tiles, 5);
    let (steps, ids) = {
        let t = tiles.tile_trainer(home).unwrap();
        (t.step_count(), t.keyframes().iter().map(|k| k.id).collect::<Vec<_>>())
    };
    assert_eq!(ids, vec![0, 1, 2]);
    let before = tiles.trainer_mut().render(&first[1].pose, &first[1].intrinsics).unwrap();

    // the vehicle moves on: the first tile goes to disk, the new one alone is in memory
    let far = views_at(2, 35.0, 5.0);
    for v in &far {
        assert!(add(&mut tiles, v).1.is_empty());
    }
    let away = TileId { x: 3, y: 0 };
    assert_eq!(tiles.tiles().unwrap().current(), away);
    assert_eq!(tiles.tiles().unwrap().active_count(), 1);
    assert!(!tiles.tiles().unwrap().is_active(home) && tiles.tiles().unwrap().tile_path(home).exists());
    assert_eq!(tiles.tile_trainer(away).unwrap().keyframes().iter().map(|k| k.id).collect::<Vec<_>>(), [3, 4]);

    // a view of the first tile brings it back with its training
    let (tile, problems) = view(&mut tiles, &first[1].pose);
    assert_eq!((tile, problems.len()), (home, 0));
    let back = tiles.tile_trainer(home).unwrap();
    assert_eq!(back.step_count(), steps);
    let after = back.render(&first[1].pose, &first[1].intrinsics).unwrap();
    assert_eq!(before.rgb, after.rgb);
    // the current tile stays in memory beside it until the budget is enforced again
    assert!(tiles.tiles().unwrap().is_active(away));

    // a new session finds both tiles on disk and goes on numbering keyframes after them
    assert!(tiles.save_tiles().is_empty());
    drop(tiles);
    let resumed = Trainer::load(&dir.path().join(home.file_name())).unwrap();
    // a folder cut with another tiling is refused, and the model stays one trainer
    let mut other = Model::new(Trainer::load(&dir.path().join(home.file_name())).unwrap());
    let err = other.start_tiles(SubmapConfig { tile_m: 12.0, ..tiling(1) }, BackendChoice::Cpu, dir.path());
    assert!(matches!(err, Err(SubmapError::OtherTiling(..))), "{err:?}");
    assert!(other.tiles().is_none());
    let (stored, files) = stored_tiles(dir.path()).unwrap();
    assert_eq!((stored.tile_m, files.iter().map(|f| f.0).collect::<Vec<_>>()), (10.0, vec![home, away]));
    let mut again = resume(tiling(1), dir.path(), resumed);
    assert_eq!((again.tiles().unwrap().tiles(), again.tiles().unwrap().current()), (vec![home, away], home));
    assert_eq!(add(&mut again, &first[0]).0, 5);
}

#[test]
fn a_corrupt_tile_retrains_from_its_keyframes_and_the_others_are_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let home = TileId { x: 0, y: 0 };
    let first = views_at(3, 5.0, 5.0);
    let mut tiles = open(tiling(1), dir.path(), &first[0]);
    first[1..].iter().for_each(|v| drop(add(&mut tiles, v)));
    train(&mut tiles, 3);
    views_at(2, 35.0, 5.0).iter().for_each(|v| drop(add(&mut tiles, v)));
    views_at(2, 65.0, 5.0).iter().for_each(|v| drop(add(&mut tiles, v)));
    let middle = TileId { x: 3, y: 0 };
    let middle_bytes = std::fs::read(tiles.tiles().unwrap().tile_path(middle)).unwrap();

    // the first tile's checkpoint is damaged on disk
    let path = tiles.tiles().unwrap().tile_path(home);
    let mut bytes = std::fs::read(&path).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 0xff;
    std::fs::write(&path, &bytes).unwrap();
    let (tile, problems) = view(&mut tiles, &first[0].pose);
    assert_eq!(tile, home);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].kind.contains("retrains"), "{problems:?}");
    assert!(problems[0].detail.contains("3 archived keyframes restored, 0 unreadable"), "{problems:?}");
    let retrained = tiles.tile_trainer(home).unwrap();
    assert_eq!(retrained.keyframes().iter().map(|k| k.id).collect::<Vec<_>>(), [0, 1, 2]);
    assert_eq!(retrained.keyframes()[1].rgb, first[1].rgb);
    assert_eq!(retrained.step_count(), 0);
    assert_eq!(std::fs::read(tiles.tiles().unwrap().tile_path(middle)).unwrap(), middle_bytes);

    // a missing checkpoint retrains the same way
    let middle_path = tiles.tiles().unwrap().tile_path(middle);
    std::fs::remove_file(&middle_path).unwrap();
    let (_, problems) = view(&mut tiles, &views_at(2, 35.0, 5.0)[0].pose);
    assert!(problems.iter().any(|p| p.detail.contains("2 archived keyframes restored")), "{problems:?}");
}

#[test]
fn a_tile_that_cannot_be_written_stays_in_memory_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let home = TileId { x: 0, y: 0 };
    let first = views_at(2, 5.0, 5.0);
    let mut tiles = open(tiling(1), dir.path(), &first[0]);
    drop(add(&mut tiles, &first[1]));
    // a folder where the checkpoint must go: the rename over it fails as a full disk would
    std::fs::create_dir(tiles.tiles().unwrap().tile_path(home)).unwrap();
    let (_, problems) = add(&mut tiles, &views_at(2, 35.0, 5.0)[0]);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert_eq!(problems[0].tile, Some(home));
    assert!(problems[0].kind.contains("stays in memory"));
    assert!(tiles.tiles().unwrap().is_active(home) && tiles.tile_trainer(home).unwrap().keyframes().len() == 2);
    // once it can be written, the next keyframe freezes it
    std::fs::remove_dir(tiles.tiles().unwrap().tile_path(home)).unwrap();
    assert!(add(&mut tiles, &views_at(2, 36.0, 5.0)[0]).1.is_empty());
    assert!(!tiles.tiles().unwrap().is_active(home) && tiles.tiles().unwrap().tile_path(home).is_file());
}

#[test]
fn keyframes_near_a_border_train_both_tiles_under_one_id() {
    let dir = tempfile::tempdir().unwrap();
    let v = &views_at(2, 9.0, 5.0)[0];
    let mut tiles = open(tiling(4), dir.path(), v);
    let id = 0;
    // the neighbour is known, not made: it is made from the archive when a view needs it
    let neighbour = TileId { x: 1, y: 0 };
    assert_eq!(tiles.tiles().unwrap().tiles(), [TileId { x: 0, y: 0 }, neighbour]);
    assert!(!tiles.tiles().unwrap().is_active(neighbour));
    let beyond = Translation3::new(3.0, 0.0, 0.0) * v.pose;
    assert_eq!(view(&mut tiles, &beyond), (neighbour, vec![]));
    for tile in [TileId { x: 0, y: 0 }, TileId { x: 1, y: 0 }] {
        let ids: Vec<u64> = tiles.tile_trainer(tile).unwrap().keyframes().iter().map(|k| k.id).collect();
        assert_eq!(ids, [id], "{tile}");
    }
}

#[test]
fn an_odometry_jump_off_the_map_changes_no_tile() {
    let dir = tempfile::tempdir().unwrap();
    let v = &views_at(2, 5.0, 5.0);
    let mut tiles = open(tiling(2), dir.path(), &v[0]);
    let mut jumped = v[1].clone();
    jumped.pose = Translation3::new(1e12, 0.0, 0.0) * jumped.pose;
    let err = tiles.add_keyframe(keyframe(&jumped, &jumped.rgb, jumped.pose)).unwrap_err();
    assert!(matches!(err, SubmapError::OutsideMap(_)), "{err}");
    // a bad image is refused by the tile before anything is archived
    let err = tiles.add_keyframe(keyframe(&v[1], &v[1].rgb[1..], v[1].pose)).unwrap_err();
    assert!(err.to_string().contains("values"), "{err}");
    assert_eq!(tiles.tiles().unwrap().tiles().len(), 1);
    assert_eq!(tiles.tile_trainer(TileId { x: 0, y: 0 }).unwrap().keyframes().len(), 1);
    // a bad image in another tile: training stays on this one, and no tile is made for it
    let far = &views_at(2, 35.0, 5.0)[0];
    assert!(tiles.add_keyframe(keyframe(far, &far.rgb[1..], far.pose)).is_err());
    assert_eq!((tiles.tiles().unwrap().current(), tiles.tiles().unwrap().tiles().len()), (TileId { x: 0, y: 0 }, 1));
    // the next good keyframe takes the next id
    assert_eq!(add(&mut tiles, &v[1]).0, 1);
}

#[test]
fn a_keyframe_shared_with_a_frozen_tile_joins_it_when_it_is_loaded() {
    let dir = tempfile::tempdir().unwrap();
    let first = views_at(2, 5.0, 5.0);
    let mut tiles = open(tiling(1), dir.path(), &first[0]);
    let home = TileId { x: 0, y: 0 };
    train(&mut tiles, 2);
    add(&mut tiles, &views_at(1, 35.0, 5.0)[0]);
    assert!(!tiles.tiles().unwrap().is_active(home));
    // back next door, looking 0.5 m past the border: meant for the frozen tile too
    let (id, problems) = add(&mut tiles, &views_at(1, 10.5, 5.0)[0]);
    assert!(problems.is_empty(), "{problems:?}");
    assert_eq!(tiles.tiles().unwrap().current(), TileId { x: 1, y: 0 });
    assert!(!tiles.tiles().unwrap().is_active(home), "no tile loaded for it");
    let (tile, problems) = view(&mut tiles, &first[0].pose);
    assert_eq!((tile, problems.len()), (home, 0));
    let back = tiles.tile_trainer(home).unwrap();
    assert_eq!(back.keyframes().iter().map(|k| k.id).collect::<Vec<_>>(), [0, id]);
    assert_eq!(back.step_count(), 2, "its training kept");
}

#[test]
fn an_evaluation_loads_each_frozen_tile_once_whatever_the_order_of_its_frames() {
    use crate::TrainClock;
    use crate::evaluation::{EvalPoses, HeldFrame, HeldOut};
    let dir = tempfile::tempdir().unwrap();
    let (home, next) = (views_at(2, 5.0, 5.0), views_at(2, 15.0, 5.0));
    let mut tiles = open(tiling(1), dir.path(), &home[0]);
    for v in [&home[1], &next[0], &next[1], &views_at(1, 35.0, 5.0)[0]] {
        assert!(add(&mut tiles, v).1.is_empty());
    }
    let set = tiles.tiles().unwrap();
    let (first, second) = (TileId { x: 0, y: 0 }, TileId { x: 1, y: 0 });
    assert_eq!(set.current(), TileId { x: 3, y: 0 });
    assert!(!set.is_active(first) && !set.is_active(second));
    let before = set.traffic();
    assert!(before.freezes >= 2, "{before:?}");
    // held-out frames that alternate between the two frozen tiles
    let frames = [&home[0], &next[0], &home[1], &next[1]];
    let held: Vec<HeldFrame> = frames
        .iter()
        .enumerate()
        .map(|(index, v)| HeldFrame {
            index,
            stamp_ns: 0,
            pose: v.pose,
            intrinsics: v.intrinsics,
            image: image::RgbImage::from_raw(v.intrinsics.width, v.intrinsics.height, v.rgb.clone()).unwrap(),
            raw: None,
        })
        .collect();
    let mut evaluation = HeldOut::new(held, Vec::new(), None, None);
    let row =
        evaluation.evaluate(&mut tiles, TrainClock::default(), None, EvalPoses::System, |_, _, _| Ok(())).unwrap();
    assert_eq!(row.frames, 4);
    assert_eq!(tiles.tiles().unwrap().traffic().loads - before.loads, 2, "each tile loaded once");
}

#[test]
fn a_tile_coming_in_never_takes_memory_beyond_the_budget() {
    let dir = tempfile::tempdir().unwrap();
    // four tiles in a row, visited out and back, and views of each on the way
    let rows: Vec<Vec<View>> = [5.0, 15.0, 25.0, 35.0].iter().map(|&x| views_at(2, x, 5.0)).collect();
    let mut tiles = open(tiling(2), dir.path(), &rows[0][0]);
    let walk = [0usize, 1, 2, 3, 2, 1, 0];
    for (k, &i) in walk.iter().enumerate() {
        let v = &rows[i][k % 2];
        assert!(add(&mut tiles, v).1.is_empty());
        let (_, problems) = view(&mut tiles, &rows[(i + 2) % 4][0].pose);
        assert!(problems.is_empty(), "{problems:?}");
        let set = tiles.tiles().unwrap();
        assert!(set.active_count() <= 2, "{}", set.active_count());
    }
    let traffic = tiles.tiles().unwrap().traffic();
    assert!(traffic.loads >= 3 && traffic.freezes >= 3, "the walk moved tiles in and out: {traffic:?}");
    // before a tile comes in, one goes out: never a third trainer, not even for a moment
    assert_eq!(traffic.most_in_memory, 2, "{traffic:?}");
}
