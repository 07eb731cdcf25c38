//! The 57 Atari games of the benchmark, their named sets and their human / random scores.
//!
//! Scores: the per-game random-agent and human-player returns of Mnih et al. 2015 (Nature
//! DQN, 49 games) completed by Badia et al. 2020 (Agent57) for the rest — the table every
//! human-normalized Atari figure since uses (DeepMind's DQN Zoo `atari_data`, rliable). Both
//! were measured under up-to-30 no-op starts, which isorl's Atari envs reproduce.

/// One game: its envpool id stem (`Breakout` of `Breakout-v5`), its ROM file stem as ale-py
/// ships it (`breakout` of `breakout.bin`), and the reference scores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Game {
    /// The envpool / Gymnasium name (`KungFuMaster`).
    pub name: &'static str,
    /// The ROM file stem (`kung_fu_master`).
    pub rom: &'static str,
    /// Mean return of the uniform random policy.
    pub random: f64,
    /// Mean return of the human tester.
    pub human: f64,
}

impl Game {
    /// The envpool-style environment id, `<Name>-v5`.
    pub fn id(&self) -> String {
        format!("{}-v5", self.name)
    }

    /// `(score − random) / (human − random)`: 0 is random play, 1 is human level.
    pub fn human_normalized(&self, score: f64) -> f64 {
        (score - self.random) / (self.human - self.random)
    }
}

macro_rules! games {
    ($(($name:literal, $rom:literal, $random:literal, $human:literal)),* $(,)?) => {
        /// The 57 games, alphabetically.
        pub const ATARI57: &[Game] = &[
            $(Game { name: $name, rom: $rom, random: $random, human: $human }),*
        ];
    };
}

games![
    ("Alien", "alien", 227.8, 7127.7),
    ("Amidar", "amidar", 5.8, 1719.5),
    ("Assault", "assault", 222.4, 742.0),
    ("Asterix", "asterix", 210.0, 8503.3),
    ("Asteroids", "asteroids", 719.1, 47388.7),
    ("Atlantis", "atlantis", 12850.0, 29028.1),
    ("BankHeist", "bank_heist", 14.2, 753.1),
    ("BattleZone", "battle_zone", 2360.0, 37187.5),
    ("BeamRider", "beam_rider", 363.9, 16926.5),
    ("Berzerk", "berzerk", 123.7, 2630.4),
    ("Bowling", "bowling", 23.1, 160.7),
    ("Boxing", "boxing", 0.1, 12.1),
    ("Breakout", "breakout", 1.7, 30.5),
    ("Centipede", "centipede", 2090.9, 12017.0),
    ("ChopperCommand", "chopper_command", 811.0, 7387.8),
    ("CrazyClimber", "crazy_climber", 10780.5, 35829.4),
    ("Defender", "defender", 2874.5, 18688.9),
    ("DemonAttack", "demon_attack", 152.1, 1971.0),
    ("DoubleDunk", "double_dunk", -18.6, -16.4),
    ("Enduro", "enduro", 0.0, 860.5),
    ("FishingDerby", "fishing_derby", -91.7, -38.7),
    ("Freeway", "freeway", 0.0, 29.6),
    ("Frostbite", "frostbite", 65.2, 4334.7),
    ("Gopher", "gopher", 257.6, 2412.5),
    ("Gravitar", "gravitar", 173.0, 3351.4),
    ("Hero", "hero", 1027.0, 30826.4),
    ("IceHockey", "ice_hockey", -11.2, 0.9),
    ("Jamesbond", "jamesbond", 29.0, 302.8),
    ("Kangaroo", "kangaroo", 52.0, 3035.0),
    ("Krull", "krull", 1598.0, 2665.5),
    ("KungFuMaster", "kung_fu_master", 258.5, 22736.3),
    ("MontezumaRevenge", "montezuma_revenge", 0.0, 4753.3),
    ("MsPacman", "ms_pacman", 307.3, 6951.6),
    ("NameThisGame", "name_this_game", 2292.3, 8049.0),
    ("Phoenix", "phoenix", 761.4, 7242.6),
    ("Pitfall", "pitfall", -229.4, 6463.7),
    ("Pong", "pong", -20.7, 14.6),
    ("PrivateEye", "private_eye", 24.9, 69571.3),
    ("Qbert", "qbert", 163.9, 13455.0),
    ("Riverraid", "riverraid", 1338.5, 17118.0),
    ("RoadRunner", "road_runner", 11.5, 7845.0),
    ("Robotank", "robotank", 2.2, 11.9),
    ("Seaquest", "seaquest", 68.4, 42054.7),
    ("Skiing", "skiing", -17098.1, -4336.9),
    ("Solaris", "solaris", 1236.3, 12326.7),
    ("SpaceInvaders", "space_invaders", 148.0, 1668.7),
    ("StarGunner", "star_gunner", 664.0, 10250.0),
    ("Surround", "surround", -10.0, 6.5),
    ("Tennis", "tennis", -23.8, -8.3),
    ("TimePilot", "time_pilot", 3568.0, 5229.2),
    ("Tutankham", "tutankham", 11.4, 167.6),
    ("UpNDown", "up_n_down", 533.4, 11693.2),
    ("Venture", "venture", 0.0, 1187.5),
    ("VideoPinball", "video_pinball", 0.0, 17667.9),
    ("WizardOfWor", "wizard_of_wor", 563.5, 4756.5),
    ("YarsRevenge", "yars_revenge", 3092.9, 54576.9),
    ("Zaxxon", "zaxxon", 32.5, 9173.3),
];

/// Atari-10 (Aitchison et al. 2023, docs/algorithms.md §5): ten games whose scores predict the
/// 57-game median well.
pub const ATARI10: &[&str] = &[
    "BattleZone",
    "DoubleDunk",
    "NameThisGame",
    "Phoenix",
    "Qbert",
    "Amidar",
    "Bowling",
    "Frostbite",
    "KungFuMaster",
    "Riverraid",
];

/// The game of an envpool-style id (`Breakout-v5`), case-sensitive as envpool's ids are.
pub fn game_of_id(id: &str) -> Option<&'static Game> {
    let name = id.strip_suffix("-v5")?;
    ATARI57.iter().find(|g| g.name == name)
}

/// The game called `name` (`Breakout`).
pub fn game(name: &str) -> Option<&'static Game> {
    ATARI57.iter().find(|g| g.name == name)
}

/// The ids of a named game set: `atari10` or `atari57`.
pub fn game_set(name: &str) -> Option<Vec<String>> {
    match name {
        "atari10" => Some(ATARI10.iter().map(|n| format!("{n}-v5")).collect()),
        "atari57" => Some(ATARI57.iter().map(Game::id).collect()),
        _ => None,
    }
}

/// Whether `id` looks like an Atari id (`<Something>-v5`), known game or not: such ids get
/// Atari-specific errors.
pub fn looks_atari(id: &str) -> bool {
    id.ends_with("-v5") && crate::mujoco::task_of_id(id).is_none()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_has_57_distinct_games_and_atari10_is_inside_it() {
        assert_eq!(ATARI57.len(), 57);
        let mut names: Vec<&str> = ATARI57.iter().map(|g| g.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), 57);
        assert_eq!(ATARI10.len(), 10);
        for n in ATARI10 {
            assert!(game(n).is_some(), "{n}");
        }
        // Human beats random everywhere, so normalization never divides by zero or flips.
        for g in ATARI57 {
            assert!(g.human > g.random, "{}", g.name);
        }
    }

    #[test]
    fn ids_and_normalization() {
        let b = game_of_id("Breakout-v5").unwrap();
        assert_eq!(b.rom, "breakout");
        assert!((b.human_normalized(30.5) - 1.0).abs() < 1e-12);
        assert!(b.human_normalized(1.7).abs() < 1e-12);
        assert!(game_of_id("breakout-v5").is_none());
        assert!(game_of_id("Breakout-v4").is_none());
        assert_eq!(game_set("atari10").unwrap()[0], "BattleZone-v5");
        assert_eq!(game_set("atari57").unwrap().len(), 57);
        assert!(game_set("atari100").is_none());
    }
}
