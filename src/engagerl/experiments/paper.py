"""What the seed paper reports: Tables I-IV and the claims of its text, as data.

Source: the seed paper (``seeds/000_4af4f5bd87a119c3.txt``), "Online adaptation to human
engagement perturbations in simulated human-robot interaction using hybrid reinforcement
learning". Tables I-IV are printed at its end: for each impulse duration 1..10 trials, the mean,
standard deviation, 25th and 75th percentiles over 50 runs of one metric. The values below were
typed in from that text, cell by cell; nothing here is a result of ours.
"""

from __future__ import annotations

from dataclasses import dataclass

STATS = ("mean", "std", "q25", "q75")


@dataclass(frozen=True)
class PaperTable:
    """One of Tables I-IV: ``rows[d - 1]`` holds (mean, std, q25, q75) for duration d."""

    number: str
    key: str
    title: str
    metric: str
    rows: tuple[tuple[float, float, float, float], ...]

    @property
    def durations(self) -> tuple[int, ...]:
        return tuple(range(1, len(self.rows) + 1))

    def cell(self, duration: int, stat: str) -> float:
        return self.rows[duration - 1][STATS.index(stat)]

    def citation(self, duration: int) -> str:
        return f"seed paper, Table {self.number}, perturbation duration {duration}"


# Seed paper, Table I "Engagement MAD values" (rows: perturbation duration 1..10).
TABLE_I = PaperTable("I", "engagement_mad", "Engagement MAD values", "engagement_mad", (
    (0.34939, 0.17679, 0.23192, 0.45413),
    (0.52831, 0.14063, 0.44253, 0.60892),
    (0.68629, 0.22575, 0.53915, 0.77973),
    (0.89065, 0.17484, 0.77258, 0.99155),
    (1.0118, 0.31078, 0.81102, 1.1657),
    (1.2232, 0.34815, 0.99221, 1.3546),
    (1.2957, 0.61759, 0.96951, 1.4515),
    (1.249, 0.38641, 1.0064, 1.5177),
    (1.3374, 0.39675, 1.036, 1.6112),
    (1.4415, 0.44524, 1.1093, 1.7176),
))

# Seed paper, Table II "Action parameter MAD values".
TABLE_II = PaperTable("II", "param_mad", "Action parameter MAD values", "param_mad", (
    (1.0337, 0.42043, 0.7643, 1.2693),
    (1.1584, 0.35795, 0.89604, 1.3987),
    (1.2774, 0.31868, 1.0767, 1.4055),
    (1.3416, 0.29543, 1.1319, 1.5626),
    (1.4847, 0.30732, 1.2685, 1.7003),
    (1.6898, 0.35503, 1.4562, 1.9139),
    (1.5712, 0.44293, 1.2896, 1.7477),
    (1.7163, 0.3111, 1.5788, 1.9216),
    (1.9387, 0.48988, 1.5668, 2.2712),
    (1.8471, 0.37307, 1.5986, 2.1704),
))

# Seed paper, Table III "Engagement max deviation".
TABLE_III = PaperTable("III", "max_deviation", "Engagement max deviation", "max_deviation", (
    (1.1558, 0.48699, 0.88976, 1.3209),
    (1.7664, 0.36121, 1.6266, 1.8775),
    (2.2081, 0.56905, 1.9838, 2.6328),
    (2.8998, 0.45312, 2.5507, 3.2255),
    (3.2186, 0.75891, 2.7269, 3.7832),
    (3.8114, 0.72485, 3.3217, 4.3216),
    (4.0132, 1.1746, 3.5341, 4.6),
    (4.0311, 0.98245, 3.3356, 4.8395),
    (4.2334, 1.1234, 3.3556, 5.0483),
    (4.5097, 1.0771, 3.8666, 5.2737),
))

# Seed paper, Table IV "Number of trials to 90%".
TABLE_IV = PaperTable("IV", "trials_to_90", "Number of trials to 90%", "trials_to_90", (
    (1.4, 2.8714, 0.0, 0.0),
    (5.72, 3.5516, 3.0, 8.0),
    (6.2, 4.6861, 3.0, 7.0),
    (5.3, 3.6936, 3.0, 6.0),
    (7.66, 4.7536, 4.0, 11.0),
    (9.0, 5.9074, 5.0, 11.0),
    (9.42, 6.2632, 5.0, 11.0),
    (11.5, 7.0226, 7.0, 14.0),
    (11.6, 8.1039, 6.0, 16.0),
    (12.2, 9.6637, 6.0, 16.0),
))

TABLES: tuple[PaperTable, ...] = (TABLE_I, TABLE_II, TABLE_III, TABLE_IV)
TABLE_FILES: dict[str, str] = {
    "engagement_mad": "table1_engagement_mad.csv",
    "param_mad": "table2_param_mad.csv",
    "max_deviation": "table3_max_deviation.csv",
    "trials_to_90": "table4_trials_to_90.csv",
}
RUNS = 50  # runs behind each table row (seed paper, Section III.B)

# The claims of the text that the reproduction checks (ids used in report.md).
CLAIMS: dict[str, str] = {
    "C1": "meta reaches the highest engagement of the three models in Fig. 1 "
          "(Section III.A: 'achieved the best performance')",
    "C2": "fixed never exceeds an engagement of 6 on average in any block "
          "(Section III.A: 'never exceeded an engagement over 6 for every interval')",
    "C3": "kalman-ql adapts fast but its engagement decreases over blocks "
          "(Section III.A: 'adapted fast but progressively decreased')",
    "C4": "after a 100 % step change engagement stays above 7 and is above 9 again within "
          "about 15 trials (Section III.B, Figs. 2-3)",
    "C5": "a 1-trial impulse leaves engagement above 9 (Section III.B, Fig. 4)",
    "C6": "MADs and recovery time grow with the impulse's duration (Section III.B, Fig. 5, "
          "Tables I-IV)",
    "C7": "after every perturbation the agent returns to the optimum (Section III.B: 'no matter "
          "how long the perturbation, the algorithm will always reconverge')",
    "C8": "deviations grow with the measurement noise, with robust behaviour up to "
          "sigma_n = 2 (Section III.B, Fig. 6)",
    "C9": "when engagement drops, beta drops and sigma rises (Section III.A, Fig. 1)",
    "C9h": "C9 on the head-pose agent: after a step change of mu* (engagement drops) beta "
           "drops and sigma rises (Section III.A's mechanism, read on Fig. 3's protocol)",
}
