// The utility alarm's sound (Web Audio): caution beeps twice a second at 880 Hz, stop sounds a
// fast 1320 Hz pulse. Mute silences the level that is sounding; a higher level sounds again.
// `state` is exposed for the tests as window.digsight.audio.

export class AlarmSound {
  constructor() {
    this.ctx = null;
    this.osc = null;
    this.gain = null;
    this.pulse = null;
    this.state = { level: 'clear', playing: false, muted: false, mutedLevel: null, contextState: 'none' };
    // A tablet's browser only lets a page make sound after a touch: any touch resumes it.
    const resume = () => this.ctx && this.ctx.state !== 'running' && this.ctx.resume().then(() => this.sync());
    addEventListener('pointerdown', resume, { passive: true });
    addEventListener('keydown', resume, { passive: true });
  }

  context() {
    if (!this.ctx) {
      const Ctx = window.AudioContext || window.webkitAudioContext;
      if (!Ctx) return null;
      this.ctx = new Ctx();
      this.ctx.onstatechange = () => this.sync();
    }
    return this.ctx;
  }

  /** The alarm level the current Fix says ('clear', 'caution', 'stop'; 'clear' without one). */
  setLevel(level) {
    const rank = { clear: 0, caution: 1, stop: 2 };
    if (this.state.muted && rank[level] > rank[this.state.mutedLevel || 'clear']) {
      this.state.muted = false; // worse than what was muted: sound again
    }
    if (level === 'clear') {
      this.state.muted = false;
      this.state.mutedLevel = null;
    }
    this.state.level = level;
    this.sync();
  }

  toggleMute() {
    if (this.state.muted) {
      this.state.muted = false;
    } else if (this.state.level !== 'clear') {
      this.state.muted = true;
      this.state.mutedLevel = this.state.level;
    }
    const ctx = this.context();
    if (ctx && ctx.state !== 'running') ctx.resume().then(() => this.sync());
    this.sync();
  }

  sync() {
    const want = this.state.level !== 'clear' && !this.state.muted;
    if (want) this.start(this.state.level);
    else this.silence();
    this.state.contextState = this.ctx ? this.ctx.state : 'none';
    this.state.playing = !!this.osc && !!this.ctx && this.ctx.state === 'running';
  }

  start(level) {
    const ctx = this.context();
    if (!ctx) return;
    if (ctx.state === 'suspended') ctx.resume().then(() => this.sync()).catch(() => {});
    const freq = level === 'stop' ? 1320 : 880;
    const period = level === 'stop' ? 0.15 : 0.5;
    if (this.osc && this.playingLevel === level) return;
    this.silence();
    this.osc = ctx.createOscillator();
    this.osc.type = 'square';
    this.osc.frequency.value = freq;
    this.gain = ctx.createGain();
    this.gain.gain.value = 0;
    this.osc.connect(this.gain).connect(ctx.destination);
    this.osc.start();
    this.playingLevel = level;
    let on = false;
    const beat = () => {
      on = !on;
      if (this.gain) this.gain.gain.setTargetAtTime(on ? 0.2 : 0, ctx.currentTime, 0.005);
    };
    beat();
    this.pulse = setInterval(beat, period * 1000);
  }

  silence() {
    clearInterval(this.pulse);
    this.pulse = null;
    if (this.osc) {
      try {
        this.osc.stop();
      } catch (e) {
        /* already stopped */
      }
      this.osc.disconnect();
      this.osc = null;
    }
    this.gain = null;
    this.playingLevel = null;
  }
}
