# The figures `make bench` reports (benchmarks/run.py), in the table's order: goal and format.
# A goal `OP NUMBER [unit]` (>=, <=, <, >; a bare number means ==) is checked; one starting
# with `-` is reported only. The goals are issue #6's, the recording ones issue #12's.

offline_steps_per_s: {goal: ">= 50000", format: "{:,.0f}"}
speedup_vs_python_control: {goal: ">= 100x", format: "{:.1f}x"}
offline_steps_per_s_single_thread_blas: {goal: "-", format: "{:,.0f}"}
speedup_vs_python_control_cpu: {goal: "-", format: "{:.1f}x"}
evaluation_wall_s: {goal: "-", format: "{:.2f} s"}
evaluation_wall_s_single_thread_blas: {goal: "-", format: "{:.2f} s"}
pingpong_roundtrips_per_s: {goal: "- (baseline, EventsExecutor)", format: "{:,.0f}"}
lockstep_samples_per_s: {goal: "-", format: "{:,.0f}"}
lockstep_to_pingpong_ratio: {goal: ">= 0.8", format: "{:.2f}"}
pingpong_single_threaded_roundtrips_per_s: {goal: "-", format: "{:,.0f}"}
lockstep_single_threaded_samples_per_s: {goal: "-", format: "{:,.0f}"}
lockstep_single_threaded_to_pingpong_single_threaded_ratio: {goal: "-", format: "{:.2f}"}
pingpong_fifo_roundtrips_per_s: {goal: "-", format: "{:,.0f}"}
lockstep_fifo_samples_per_s: {goal: "-", format: "{:,.0f}"}
lockstep_fifo_to_best_pingpong_ratio: {goal: ">= 0.8", format: "{:.2f}"}
realtime_latency_p50_ms: {goal: "-", format: "{:.3f} ms"}
realtime_latency_p99_ms: {goal: "< 1 ms", format: "{:.3f} ms"}
realtime_latency_max_ms: {goal: "-", format: "{:.3f} ms"}
realtime_late_fraction: {goal: "< 0.001", format: "{:.4f}"}
realtime_deadline_miss_fraction: {goal: "-", format: "{:.4f}"}
realtime_samples_per_s: {goal: "-", format: "{:,.0f}"}
realtime_fifo_latency_p50_ms: {goal: "-", format: "{:.3f} ms"}
realtime_fifo_latency_p99_ms: {goal: "< 1 ms", format: "{:.3f} ms"}
realtime_fifo_latency_max_ms: {goal: "-", format: "{:.3f} ms"}
realtime_fifo_late_fraction: {goal: "< 0.001", format: "{:.4f}"}
realtime_fifo_samples_per_s: {goal: "-", format: "{:,.0f}"}
lockstep_recorded_samples_per_s: {goal: "-", format: "{:,.0f}"}
lockstep_recorded_to_lockstep_ratio: {goal: "-", format: "{:.2f}"}
lockstep_recorded_lost_samples: {goal: "0", format: "{:.0f}"}
realtime_recorded_deadline_miss_fraction: {goal: "-", format: "{:.4f}"}
recording_deadline_miss_cost_pp: {goal: "<= 1 pp", format: "{:+.2f} pp"}
realtime_recorded_latency_p99_ms: {goal: "-", format: "{:.3f} ms"}
realtime_recorded_lost_samples: {goal: "- (counted)", format: "{:.0f}"}
realtime_fifo_recorded_deadline_miss_fraction: {goal: "-", format: "{:.4f}"}
recording_fifo_deadline_miss_cost_pp: {goal: "<= 1 pp", format: "{:+.2f} pp"}
realtime_fifo_recorded_latency_p99_ms: {goal: "-", format: "{:.3f} ms"}
realtime_fifo_recorded_lost_samples: {goal: "- (counted)", format: "{:.0f}"}
recorder_messages_per_s: {goal: "-", format: "{:,.0f}"}
recorder_capacity_per_cpu_s: {goal: "-", format: "{:,.0f}"}
recorder_to_realtime_message_rate: {goal: ">= 5x", format: "{:.1f}x"}
recorder_capacity_to_realtime_message_rate: {goal: ">= 5x", format: "{:.1f}x"}
realtime_single_threaded_latency_p50_ms: {goal: "-", format: "{:.3f} ms"}
realtime_single_threaded_latency_p99_ms: {goal: "-", format: "{:.3f} ms"}
realtime_single_threaded_late_fraction: {goal: "-", format: "{:.4f}"}
realtime_single_threaded_samples_per_s: {goal: "-", format: "{:,.0f}"}
