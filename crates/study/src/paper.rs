//! The paper's reported numbers, in one place: Table I as printed (mean ± standard
//! deviation over its episodes) and what its ± columns imply about how many episodes it
//! played (`docs/metrics.md`, "How many episodes Table I has").

/// One of Table I's columns, as the paper prints it: mean ± standard deviation over its
/// episodes, in the paper's units (rates in percent; episode length and time-to-exit in
/// decision steps, 22 at most; travel distance about speed × steps).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Printed {
    pub mean: f64,
    pub sd: f64,
}

const fn p(mean: f64, sd: f64) -> Printed {
    Printed { mean, sd }
}

/// A row of Table I.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TableOneRow {
    pub method: &'static str,
    pub reward: Printed,
    pub speed: Printed,
    pub length_steps: Printed,
    pub distance: Printed,
    pub exit_pct: Printed,
    pub collision_pct: Printed,
    pub time_to_exit_steps: Printed,
    pub halt: Printed,
}

/// Table I of the paper, row by row as printed.
pub const TABLE_ONE: [TableOneRow; 5] = [
    TableOneRow {
        method: "CQL",
        reward: p(12.82, 7.55),
        speed: p(7.67, 3.27),
        length_steps: p(14.60, 7.82),
        distance: p(111.96, 76.64),
        exit_pct: p(14.00, 34.74),
        collision_pct: p(49.00, 50.05),
        time_to_exit_steps: p(21.44, 1.62),
        halt: p(2.48, 5.11),
    },
    TableOneRow {
        method: "SAC",
        reward: p(20.66, 1.99),
        speed: p(10.42, 6.61),
        length_steps: p(21.71, 1.27),
        distance: p(228.24, 145.33),
        exit_pct: p(60.00, 49.05),
        collision_pct: p(1.50, 7.06),
        time_to_exit_steps: p(17.80, 3.43),
        halt: p(6.01, 7.76),
    },
    TableOneRow {
        method: "BC Transformer",
        reward: p(13.63, 7.82),
        speed: p(7.89, 0.16),
        length_steps: p(15.26, 8.06),
        distance: p(120.47, 63.64),
        exit_pct: p(0.00, 0.00),
        collision_pct: p(41.25, 49.29),
        time_to_exit_steps: p(22.00, 0.00),
        halt: p(0.00, 0.00),
    },
    TableOneRow {
        method: "DT",
        reward: p(20.88, 4.17),
        speed: p(15.03, 1.73),
        length_steps: p(21.02, 3.89),
        distance: p(315.86, 68.81),
        exit_pct: p(94.00, 23.78),
        collision_pct: p(6.00, 23.78),
        time_to_exit_steps: p(15.77, 1.65),
        halt: p(0.00, 0.00),
    },
    TableOneRow {
        method: "UWDT",
        reward: p(21.69, 2.01),
        speed: p(15.31, 0.79),
        length_steps: p(21.79, 1.90),
        distance: p(333.55, 33.73),
        exit_pct: p(98.75, 11.12),
        collision_pct: p(1.25, 11.12),
        time_to_exit_steps: p(15.52, 0.98),
        halt: p(0.00, 0.00),
    },
];

/// Episodes behind every Table I row: the sample standard deviation of a 0/1 rate p over
/// n episodes is sqrt(p (1 − p) n / (n − 1)), and n = 400 reproduces every printed rate's
/// ± to 0.01 (UWDT's 1.25 % is 5 / 400); 20 per density (60) cannot give 1.25 %.
pub const TABLE_ONE_EPISODES: usize = 400;

/// The row of `method` (as [`TableOneRow::method`] names it).
pub fn row(method: &str) -> &'static TableOneRow {
    TABLE_ONE
        .iter()
        .find(|r| r.method == method)
        .expect("a method of Table I")
}

/// The row as the report prints it (a markdown table row).
pub fn markdown_row(r: &TableOneRow) -> String {
    let c = |x: Printed| format!("{:.2} ± {:.2}", x.mean, x.sd);
    format!(
        "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
        r.method,
        c(r.reward),
        c(r.speed),
        c(r.length_steps),
        c(r.distance),
        c(r.exit_pct),
        c(r.collision_pct),
        c(r.time_to_exit_steps),
        c(r.halt)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ± of every rate in Table I is the sample standard deviation of its 0/1
    /// outcomes over 400 episodes (to the printed 0.01), and 60 episodes could not give it.
    #[test]
    fn table_one_rates_fit_four_hundred_episodes() {
        let sd = |pct: f64, n: f64| {
            let q = pct / 100.0;
            (q * (1.0 - q) * n / (n - 1.0)).sqrt() * 100.0
        };
        let n = TABLE_ONE_EPISODES as f64;
        for r in TABLE_ONE {
            for x in [r.exit_pct, r.collision_pct] {
                if r.method == "SAC" && x == r.collision_pct {
                    // printed 1.50 ± 7.06: the ± fits 0.5 %, not 1.5 % (docs/metrics.md)
                    continue;
                }
                assert!((sd(x.mean, n) - x.sd).abs() < 0.011, "{} {x:?}", r.method);
            }
        }
        // 1.25 % is 5 / 400; of 60 episodes it would be 0.75 episodes
        assert!((row("UWDT").collision_pct.mean / 100.0 * 60.0).fract() != 0.0);
    }
}
