// What the headset's runtime reports, turned into what the protocol carries: the head's
// tracking state, the time a pose is valid for, the pinch strength and where it came
// from, and recentres of the tracking origin. Plain C# so that each rule is tested under
// Mono; Runtime/Unity only reads the runtime's values and calls these.
namespace Vrgps.Core
{
    /// <summary>Where a hand's pinch strength came from.</summary>
    public enum PinchSource
    {
        /// <summary>XR Hands' finger shape of the index finger
        /// (<c>XRHand.CalculateFingerShape(Index, Pinch)</c>, computed from the runtime's
        /// joints with the provider's configuration: 1 at a 10 mm thumb–index tip gap, 0 at
        /// 45 mm on OpenXR).</summary>
        FingerShape,
        /// <summary>Not available (hand untracked, no pinch value): strength 0, so no
        /// pinch closes.</summary>
        None,
    }

    public static class DeviceInputs
    {
        /// <summary>The protocol's tracking state of the head from the runtime's
        /// (<c>InputDevice.isValid</c>, <c>CommonUsages.isTracked</c> and the position and
        /// rotation bits of <c>CommonUsages.trackingState</c>).</summary>
        public static TrackingState HeadTracking(bool deviceValid, bool isTracked, bool positionValid, bool rotationValid)
        {
            if (!deviceValid || !isTracked || !rotationValid) return TrackingState.NotTracked;
            return positionValid ? TrackingState.Tracked : TrackingState.Limited;
        }

        /// <summary>The longest motion-to-photon latency believed (longer: a bad reading).</summary>
        public const float MaxLatencyS = 0.1f;

        /// <summary>Frames from Update to display when the runtime says nothing: Unity
        /// renders the frame after the one it updates for, on a pipelined compositor.</summary>
        public const float FallbackFrames = 2f;

        /// <summary>The headset-clock time a pose read at <paramref name="readNs"/> is valid
        /// for. Unity's poses in Update and in XR Hands' updates are predicted to the time
        /// the frame is displayed: that is the read time plus the runtime's motion-to-photon
        /// latency (<c>XRDisplaySubsystem.TryGetMotionToPhoton</c>) when it gives a
        /// believable one, else <see cref="FallbackFrames"/> frames at the display's
        /// refresh rate (<c>TryGetDisplayRefreshRate</c>), else the read time.</summary>
        public static long PoseValidAtNs(long readNs, bool haveMotionToPhoton, float motionToPhotonS, bool haveRefreshRate, float refreshHz)
        {
            if (haveMotionToPhoton && motionToPhotonS > 0 && motionToPhotonS <= MaxLatencyS)
                return readNs + (long)(motionToPhotonS * 1e9);
            if (haveRefreshRate && refreshHz >= 30 && refreshHz <= 240)
                return readNs + (long)(FallbackFrames / refreshHz * 1e9);
            return readNs;
        }

        /// <summary>A hand's pinch strength, 0 to 1: XR Hands' finger-shape pinch when it
        /// gave one this frame, else 0; and which.</summary>
        public static float PinchStrength(bool shapeValid, float shapePinch, out PinchSource source)
        {
            if (shapeValid && !float.IsNaN(shapePinch))
            {
                source = PinchSource.FingerShape;
                return Clamp01(shapePinch);
            }
            source = PinchSource.None;
            return 0f;
        }

        /// <summary>XR Hands' finger-shape pinch for a thumb–index tip gap on OpenXR (the
        /// provider's configuration: minimumPinchDistance 0.01 m, maximumPinchDistance
        /// 0.045 m, linear between), for a headless headset that plays the runtime.</summary>
        public static float OpenXrFingerShapePinch(float gapM)
        {
            return Clamp01((0.045f - gapM) / (0.045f - 0.01f));
        }

        static float Clamp01(float v) { return v < 0 ? 0 : v > 1 ? 1 : v; }
    }

    /// <summary>Counts recentres of the tracking origin from the runtime's
    /// <c>XRInputSubsystem.trackingOriginUpdated</c> events: one recentre may raise several
    /// (OpenXR's reference-space change events), so events closer than
    /// <see cref="MergeNs"/> count once. The count goes into every <c>Status</c>; the
    /// server sees a recentre as an increase.</summary>
    public sealed class RecentreCounter
    {
        public long MergeNs = 1000000000L;
        long lastNs = long.MinValue;

        public uint Count { get; private set; }

        public void OriginUpdated(long nowNs)
        {
            if (lastNs == long.MinValue || nowNs - lastNs >= MergeNs) Count++;
            lastNs = nowNs;
        }
    }

    /// <summary>A button in the room pressed by a fingertip (no UI input module needed): it
    /// presses when the tip comes within <see cref="PressM"/> of its centre, and presses
    /// again only after the tip has left beyond <see cref="ReleaseM"/>.</summary>
    public sealed class PokeButton
    {
        public float PressM = 0.015f, ReleaseM = 0.04f;
        bool armed = true;

        /// <summary>Feeds the fingertip (untracked: nothing); true when it presses.</summary>
        public bool Update(bool tracked, Vec3 tip, Vec3 centre)
        {
            if (!tracked) return false;
            float dx = tip.X - centre.X, dy = tip.Y - centre.Y, dz = tip.Z - centre.Z;
            float d = (float)System.Math.Sqrt(dx * dx + dy * dy + dz * dz);
            if (armed && d <= PressM)
            {
                armed = false;
                return true;
            }
            if (!armed && d >= ReleaseM) armed = true;
            return false;
        }
    }
}
