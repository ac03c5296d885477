//! Tiling, freezing and reloading, and what a lost tile or a full disk does.

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use uw_nerf::config::{HashGridConfig, TrainConfig};
use uw_nerf::synthetic::{View, views};

use super::*;

fn small_config() -> NerfConfig {
    NerfConfig {
        grid: HashGridConfig { levels: 4, log2_table_size: 12, max_resolution: 128.0, ..Default::default() },
        train: TrainConfig { samples_per_step: 2048, min_rays_per_step: 64, ..Default::default() },
        ..Default::default()
    }
}

/// Tiles of 10 m with 2 m of overlap; the look point is the camera centre.
fn tiling(max_active_tiles: usize) -> SubmapConfig {
    SubmapConfig { tile_m: 10.0, overlap_m: 2.0, look_distance_m: 0.0, max_active_tiles }
}

/// The analytic scene's views, moved so that their cameras sit at `x`, `y`.
fn views_at(n: usize, x: f64, y: f64) -> Vec<View> {
    let mut all = views(n, 24, 18, 1.0);
    let first = all[0].pose.translation.vector;
    for v in &mut all {
        v.pose = Translation3::new(x - first.x, y - first.y, 0.0) * v.pose;
    }
    all
}

fn add(tiles: &mut TileSet, v: &View) -> (u64, Vec<TileProblem>) {
    tiles.add_keyframe(&v.rgb, v.intrinsics, v.pose, Some(1), None).unwrap()
}

fn train(tiles: &mut TileSet, steps: usize) {
    for _ in 0..steps {
        tiles.training_trainer().unwrap().step().unwrap();
        let current = tiles.current().unwrap();
        tiles.mark_dirty(current);
    }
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
    ] {
        assert!(matches!(bad.validate(), Err(SubmapError::Config(_))), "{bad:?}");
    }
}

#[test]
fn a_tile_left_behind_is_frozen_and_comes_back_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let mut tiles = TileSet::open(tiling(1), small_config(), BackendChoice::Cpu, dir.path()).unwrap();
    let first = views_at(3, 5.0, 5.0);
    for v in &first {
        assert!(add(&mut tiles, v).1.is_empty());
    }
    let home = TileId { x: 0, y: 0 };
    assert_eq!(tiles.current(), Some(home));
    train(&mut tiles, 5);
    let (steps, ids) = {
        let t = tiles.trainer_in_memory(home).unwrap();
        (t.step_count(), t.keyframes().iter().map(|k| k.id).collect::<Vec<_>>())
    };
    assert_eq!(ids, vec![0, 1, 2]);
    let before = tiles.training_trainer().unwrap().render(&first[1].pose, &first[1].intrinsics).unwrap();

    // the vehicle moves on: the first tile goes to disk, the new one alone is in memory
    let far = views_at(2, 35.0, 5.0);
    for v in &far {
        assert!(add(&mut tiles, v).1.is_empty());
    }
    let away = TileId { x: 3, y: 0 };
    assert_eq!(tiles.current(), Some(away));
    assert_eq!(tiles.active_count(), 1);
    assert!(!tiles.is_active(home) && tiles.tile_path(home).exists());
    assert_eq!(tiles.trainer_in_memory(away).unwrap().keyframes().iter().map(|k| k.id).collect::<Vec<_>>(), [3, 4]);

    // a view of the first tile brings it back with its training
    let (tile, problems) = tiles.tile_for_view(&first[1].pose).unwrap().unwrap();
    assert_eq!((tile, problems.len()), (home, 0));
    let back = tiles.trainer_in_memory(home).unwrap();
    assert_eq!(back.step_count(), steps);
    let after = back.render(&first[1].pose, &first[1].intrinsics).unwrap();
    assert_eq!(before.rgb, after.rgb);
    // the current tile stays in memory beside it until the budget is enforced again
    assert!(tiles.is_active(away));

    // a new session finds both tiles on disk and goes on numbering keyframes after them
    drop(tiles.save_all());
    drop(tiles);
    let mut again = TileSet::open(tiling(1), small_config(), BackendChoice::Cpu, dir.path()).unwrap();
    assert_eq!(again.tiles().collect::<Vec<_>>(), [home, away]);
    assert_eq!(add(&mut again, &first[0]).0, 5);
}

#[test]
fn a_corrupt_tile_retrains_from_its_keyframes_and_the_others_are_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let mut tiles = TileSet::open(tiling(1), small_config(), BackendChoice::Cpu, dir.path()).unwrap();
    let home = TileId { x: 0, y: 0 };
    let first = views_at(3, 5.0, 5.0);
    first.iter().for_each(|v| drop(add(&mut tiles, v)));
    train(&mut tiles, 3);
    views_at(2, 35.0, 5.0).iter().for_each(|v| drop(add(&mut tiles, v)));
    views_at(2, 65.0, 5.0).iter().for_each(|v| drop(add(&mut tiles, v)));
    let middle = TileId { x: 3, y: 0 };
    let middle_bytes = std::fs::read(tiles.tile_path(middle)).unwrap();

    // the first tile's checkpoint is damaged on disk
    let path = tiles.tile_path(home);
    let mut bytes = std::fs::read(&path).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 0xff;
    std::fs::write(&path, &bytes).unwrap();
    let (tile, problems) = tiles.tile_for_view(&first[0].pose).unwrap().unwrap();
    assert_eq!(tile, home);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].kind.contains("retrains"), "{problems:?}");
    assert!(problems[0].detail.contains("3 archived keyframes restored, 0 unreadable"), "{problems:?}");
    let retrained = tiles.trainer_in_memory(home).unwrap();
    assert_eq!(retrained.keyframes().iter().map(|k| k.id).collect::<Vec<_>>(), [0, 1, 2]);
    assert_eq!(retrained.keyframes()[1].rgb, first[1].rgb);
    assert_eq!(retrained.step_count(), 0);
    assert_eq!(std::fs::read(tiles.tile_path(middle)).unwrap(), middle_bytes);

    // a missing checkpoint retrains the same way
    let middle_path = tiles.tile_path(middle);
    std::fs::remove_file(&middle_path).unwrap();
    let (_, problems) = tiles.tile_for_view(&views_at(2, 35.0, 5.0)[0].pose).unwrap().unwrap();
    assert!(problems.iter().any(|p| p.detail.contains("2 archived keyframes restored")), "{problems:?}");
}

#[test]
fn a_tile_that_cannot_be_written_stays_in_memory_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let mut tiles = TileSet::open(tiling(1), small_config(), BackendChoice::Cpu, dir.path()).unwrap();
    let home = TileId { x: 0, y: 0 };
    views_at(2, 5.0, 5.0).iter().for_each(|v| drop(add(&mut tiles, v)));
    // a folder where the checkpoint must go: the rename over it fails as a full disk would
    std::fs::create_dir(tiles.tile_path(home)).unwrap();
    let (_, problems) = add(&mut tiles, &views_at(2, 35.0, 5.0)[0]);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert_eq!(problems[0].tile, Some(home));
    assert!(problems[0].kind.contains("stays in memory"));
    assert!(tiles.is_active(home) && tiles.trainer_in_memory(home).unwrap().keyframes().len() == 2);
    // once it can be written, the next keyframe freezes it
    std::fs::remove_dir(tiles.tile_path(home)).unwrap();
    assert!(add(&mut tiles, &views_at(2, 36.0, 5.0)[0]).1.is_empty());
    assert!(!tiles.is_active(home) && tiles.tile_path(home).is_file());
}

#[test]
fn keyframes_near_a_border_train_both_tiles_under_one_id() {
    let dir = tempfile::tempdir().unwrap();
    let mut tiles = TileSet::open(tiling(4), small_config(), BackendChoice::Cpu, dir.path()).unwrap();
    let v = &views_at(2, 9.0, 5.0)[0];
    let (id, problems) = add(&mut tiles, v);
    assert!(problems.is_empty());
    for tile in [TileId { x: 0, y: 0 }, TileId { x: 1, y: 0 }] {
        let ids: Vec<u64> = tiles.trainer_in_memory(tile).unwrap().keyframes().iter().map(|k| k.id).collect();
        assert_eq!(ids, [id], "{tile}");
    }
}

#[test]
fn an_odometry_jump_off_the_map_changes_no_tile() {
    let dir = tempfile::tempdir().unwrap();
    let mut tiles = TileSet::open(tiling(2), small_config(), BackendChoice::Cpu, dir.path()).unwrap();
    let v = &views_at(2, 5.0, 5.0);
    add(&mut tiles, &v[0]);
    let mut jumped = v[1].clone();
    jumped.pose = Translation3::new(1e12, 0.0, 0.0) * jumped.pose;
    let err = tiles.add_keyframe(&jumped.rgb, jumped.intrinsics, jumped.pose, None, None).unwrap_err();
    assert!(matches!(err, SubmapError::OutsideMap(_)), "{err}");
    // a bad image is refused by the tile before anything is archived
    let err = tiles.add_keyframe(&v[1].rgb[1..], v[1].intrinsics, v[1].pose, None, None).unwrap_err();
    assert!(err.to_string().contains("values"), "{err}");
    assert_eq!(tiles.tiles().count(), 1);
    assert_eq!(tiles.trainer_in_memory(TileId { x: 0, y: 0 }).unwrap().keyframes().len(), 1);
    // the next good keyframe takes the next id
    assert_eq!(add(&mut tiles, &v[1]).0, 1);
}
