// Where the scope's time goes, per animation frame and stage (receive: decoding and
// appending the binary frames that arrived since the last frame; trigger; range: the y
// scales; grid; traces: decimation and strokes; cursors: overlays; readouts: the tables),
// in ms smoothed over frames. The status line shows the whole frame (Scope.drawMs); the
// benchmark reads every stage.

export const STAGES = ["receive", "trigger", "range", "grid", "traces", "cursors", "readouts"];

export class Profile {
  constructor() {
    this.ms = Object.fromEntries(STAGES.map((s) => [s, 0])); // smoothed, per frame
    this.pending = Object.fromEntries(STAGES.map((s) => [s, 0])); // this frame so far
    this.frames = 0;
  }

  /** Count ms against stage in the current frame. */
  add(stage, ms) {
    this.pending[stage] += ms;
  }

  /** Close the frame: fold its stages into the smoothed figures. */
  endFrame() {
    const a = this.frames === 0 ? 1 : 0.1;
    for (const s of STAGES) {
      this.ms[s] += a * (this.pending[s] - this.ms[s]);
      this.pending[s] = 0;
    }
    this.frames += 1;
  }
}
