// The start/stop gesture on the headset: a pinch of the hand that does not touch the
// object, with the same hysteresis as the server's detector (closed below 15 mm with
// strength at least 0.8; open above 35 mm or strength below 0.5; a change must hold 60 ms),
// so the headset's cue and the server's transition agree.
namespace Vrgps.Core
{
    public sealed class PinchGesture
    {
        public float CloseM = 0.015f, OpenM = 0.035f, CloseStrength = 0.8f, OpenStrength = 0.5f;
        public long DebounceNs = 60000000L;

        bool closed;
        long candidateSinceNs = long.MinValue;
        bool candidate;

        /// <summary>Whether the pinch is closed now.</summary>
        public bool Closed { get { return closed; } }

        /// <summary>Feeds one hand sample; true on the sample where a pinch closes (the
        /// gesture that toggles recording).</summary>
        public bool Update(Hand hand, long nowNs)
        {
            if (hand == null || !hand.Tracked) return false;
            var a = hand.Joints[Hand.ThumbTip].Position;
            var b = hand.Joints[Hand.IndexTip].Position;
            float dx = a.X - b.X, dy = a.Y - b.Y, dz = a.Z - b.Z;
            float d = (float)System.Math.Sqrt(dx * dx + dy * dy + dz * dz);
            bool wantClosed;
            if (d < CloseM && hand.PinchStrength >= CloseStrength) wantClosed = true;
            else if (d > OpenM || hand.PinchStrength < OpenStrength) wantClosed = false;
            else { candidateSinceNs = long.MinValue; return false; }
            if (wantClosed == closed) { candidateSinceNs = long.MinValue; return false; }
            if (candidateSinceNs == long.MinValue || candidate != wantClosed)
            {
                candidate = wantClosed;
                candidateSinceNs = nowNs;
            }
            if (nowNs - candidateSinceNs < DebounceNs) return false;
            closed = wantClosed;
            candidateSinceNs = long.MinValue;
            return closed;
        }
    }
}
