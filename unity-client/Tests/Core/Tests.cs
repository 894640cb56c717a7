// The core's tests, run under Mono by unity-client/build.sh: every golden fixture of
// protocol/fixtures/ decodes to its JSON and re-encodes to the same bytes, every invalid
// fixture gives its error, and the queue, session, clock and pinch logic behave. Ends with
// the line "N passed, N failed".
using System;
using System.Collections.Generic;
using System.IO;
using System.Linq;
using Vrgps.Core;

namespace Vrgps.Tests
{
    public static class Program
    {
        static int passed, failed;
        static string fixtures;

        static void Check(bool ok, string what)
        {
            if (!ok) throw new Exception("check failed: " + what);
        }

        static void Run(string name, Action test)
        {
            try
            {
                test();
                passed++;
                Console.WriteLine("ok   " + name);
            }
            catch (Exception e)
            {
                failed++;
                Console.WriteLine("FAIL " + name + ": " + e.Message);
            }
        }

        public static int Main(string[] args)
        {
            fixtures = args.Length > 0 ? args[0] : "../protocol/fixtures";
            var goldens = Directory.GetFiles(fixtures, "*.bin").OrderBy(f => f, StringComparer.Ordinal).ToList();
            Run("fixtures exist", () => Check(goldens.Count >= 15, goldens.Count + " golden fixtures"));
            foreach (var bin in goldens)
            {
                string name = Path.GetFileNameWithoutExtension(bin);
                Run("fixture " + name, () => Golden(bin));
            }
            foreach (var bin in Directory.GetFiles(Path.Combine(fixtures, "invalid"), "*.bin").OrderBy(f => f, StringComparer.Ordinal))
            {
                string name = Path.GetFileNameWithoutExtension(bin);
                Run("invalid fixture " + name, () => Invalid(bin));
            }
            Run("crc32 check value", () => Check(Crc32.Compute(System.Text.Encoding.ASCII.GetBytes("123456789"), 0, 9) == 0xCBF43926u, "CRC-32 of 123456789"));
            Run("queue drops oldest poses, never controls", QueueDropsPosesFirst);
            Run("queue refuses controls past its limit without dropping", QueueControlLimit);
            Run("session retries controls until answered", SessionRetries);
            Run("session replays its context on reconnect", SessionReplay);
            Run("clock sync completes pongs and keeps the lowest delay", ClockCompletes);
            Run("clock sync starts each connection with a burst", ClockBurst);
            Run("pinch needs closing, holding and opening", PinchHysteresis);
            Run("XR Hands joint ids map to the OpenXR order both ways", JointOrderRoundTrip);
            Run("the axis editor places, moves and removes points", AxisEditing);
            Run("truncated and corrupted frames never throw anything but DecodeException", Fuzz);
            Run("the head's tracking state comes from the runtime's flags", HeadTrackingState);
            Run("poses are stamped for the time they are predicted for", PoseTimes);
            Run("the pinch strength is the runtime's finger shape, never invented", PinchStrengths);
            Run("recentres are counted once per recentre", Recentres);
            Run("a poke button presses once per approach", PokeButtons);
            Console.WriteLine(passed + " passed, " + failed + " failed");
            return failed == 0 ? 0 : 1;
        }

        static void Golden(string bin)
        {
            var bytes = File.ReadAllBytes(bin);
            var message = Codec.Decode(bytes);
            var json = MiniJson.Parse(File.ReadAllText(Path.ChangeExtension(bin, ".json")));
            var diffs = new List<string>();
            Check(MiniJson.Same(Describe.Of(message), json, "$", diffs), string.Join("; ", diffs.Take(5).ToArray()));
            var again = Codec.Encode(message);
            Check(again.SequenceEqual(bytes), "re-encoded bytes differ (" + again.Length + " vs " + bytes.Length + ")");
        }

        static void Invalid(string bin)
        {
            var want = (IDictionary<string, object>)MiniJson.Parse(File.ReadAllText(Path.ChangeExtension(bin, ".json")));
            try
            {
                Codec.Decode(File.ReadAllBytes(bin));
            }
            catch (DecodeException e)
            {
                Check(Describe.Snake(e.Code.ToString()) == (string)want["code"], e.Code + " instead of " + want["code"]);
                object offset;
                if (want.TryGetValue("offset", out offset) && offset != null)
                    Check(e.Offset == Convert.ToInt32(offset), "offset " + e.Offset + " instead of " + offset);
                return;
            }
            throw new Exception("decoded an invalid frame");
        }

        static HeadsetPose Pose(uint seq) { return new HeadsetPose { Seq = seq }; }

        static void QueueDropsPosesFirst()
        {
            var q = new SendQueue(3, 10);
            q.Enqueue(new Status());
            q.Enqueue(Pose(1));
            q.Enqueue(new SessionControl { RequestId = 7 });
            q.Enqueue(Pose(2));
            q.Enqueue(Pose(3));
            // Full (3 stream messages): the oldest pose goes, the status stays.
            var order = new List<string>();
            Message m;
            while ((m = q.TryDequeue()) != null)
                order.Add(m.Type == MessageType.HeadsetPose ? "pose" + ((HeadsetPose)m).Seq : m.Type.ToString());
            Check(string.Join(",", order.ToArray()) == "Status,SessionControl,pose2,pose3", string.Join(",", order.ToArray()));
            Check(q.Dropped == 1, "one dropped");
        }

        static void QueueControlLimit()
        {
            var q = new SendQueue(2, 2);
            Check(q.Enqueue(new VirtualPoint()), "first control");
            Check(q.Enqueue(new VirtualPoint()), "second control");
            Check(!q.Enqueue(new VirtualPoint()), "third refused");
            for (int i = 0; i < 10; i++) q.Enqueue(Pose((uint)i));
            Check(q.Count == 4 && q.Dropped == 8, "2 controls and the 2 newest poses: " + q.Count);
        }

        static void SessionRetries()
        {
            var s = new Session { RetryNs = 1000 };
            var a = s.Control(Command.StartRecording, 0);
            var b = s.SelectObject("box-1", PartClass.Lid, 0);
            Check(a.RequestId != b.RequestId, "ids are unique");
            Check(s.Due(0).Count == 2, "both due at once");
            Check(s.Due(500).Count == 0, "not again before the retry time");
            Check(s.Answered(a.RequestId), "ack");
            var due = s.Due(1500);
            Check(due.Count == 1 && due[0].RequestId == b.RequestId, "the unanswered one again, same id");
            Check(!s.Answered(999), "unknown ids are not pending");
        }

        static void SessionReplay()
        {
            var s = new Session();
            s.SelectObject("box-1", PartClass.Door, 0);
            s.SetView(2, 0);
            s.Point(AxisPoint.Q1, PointAction.Placed, new Vec3(1, 2, 3), 0);
            s.Point(AxisPoint.Q2, PointAction.Placed, new Vec3(4, 5, 6), 0);
            foreach (var c in s.Due(0)) s.Answered(c.RequestId);
            s.Point(AxisPoint.Q2, PointAction.Moved, new Vec3(4, 5, 7), 0);
            var stop = s.Control(Command.StopRecording, 10);
            var replay = s.Replay(20);
            var kinds = replay.Select(m => m.Type == MessageType.SessionControl ? ((SessionControl)m).Command.ToString() : m.Type.ToString()).ToArray();
            Check(string.Join(",", kinds) == "SelectObject,SetView,VirtualPoint,VirtualPoint,StopRecording", string.Join(",", kinds));
            var q2 = (VirtualPoint)replay[3];
            Check(q2.Point == AxisPoint.Q2 && q2.Position.Z == 7 && q2.Action == PointAction.Placed, "the moved q2, as placed");
            Check(((SessionControl)replay[4]).RequestId == stop.RequestId, "a pending control keeps its id");
            s.Point(AxisPoint.Q1, PointAction.Removed, new Vec3(1, 2, 3), 30);
            Check(!s.Placed(AxisPoint.Q1) && s.Placed(AxisPoint.Q2), "a removed point is not replayed");
        }

        static void ClockCompletes()
        {
            var c = new ClockSync { IntervalNs = 100, Burst = 0 };
            var p1 = c.MaybePing(1000);
            Check(p1 != null && c.MaybePing(1050) == null, "one ping per interval");
            var p2 = c.MaybePing(1100);
            // Host = headset + 5000; the first exchange is slow (delay 400), the second fast (20).
            var done1 = c.Complete(new ClockPong { Seq = p1.Seq, T1HeadsetNs = 1000, T2HostNs = 6300, T3HostNs = 6300, T4HeadsetNs = 0 }, 1400);
            var done2 = c.Complete(new ClockPong { Seq = p2.Seq, T1HeadsetNs = 1100, T2HostNs = 6110, T3HostNs = 6110, T4HeadsetNs = 0 }, 1120);
            Check(done1 != null && done1.T4HeadsetNs == 1400, "T4 filled in");
            Check(done2 != null && c.DelayNs == 20 && c.OffsetNs == 5000, "offset " + c.OffsetNs + " delay " + c.DelayNs);
            Check(c.Complete(new ClockPong { Seq = p2.Seq, T1HeadsetNs = 1100 }, 1200) == null, "a pong answers one ping");
            Check(c.Complete(new ClockPong { Seq = 99, T1HeadsetNs = 5 }, 1200) == null, "unknown pongs are ignored");
        }

        static void ClockBurst()
        {
            var c = new ClockSync { IntervalNs = 1000, BurstIntervalNs = 10, Burst = 3 };
            c.Reset();
            var times = new List<long>();
            for (long t = 0; t < 3000; t++)
                if (c.MaybePing(t) != null) times.Add(t);
            Check(string.Join(",", times.Select(x => x.ToString()).ToArray()) == "0,10,20,1020,2020", string.Join(",", times.Select(x => x.ToString()).ToArray()));
        }

        static void HeadTrackingState()
        {
            Check(DeviceInputs.HeadTracking(true, true, true, true) == TrackingState.Tracked, "full");
            Check(DeviceInputs.HeadTracking(true, true, false, true) == TrackingState.Limited, "rotation only");
            Check(DeviceInputs.HeadTracking(true, false, true, true) == TrackingState.NotTracked, "not tracked");
            Check(DeviceInputs.HeadTracking(false, true, true, true) == TrackingState.NotTracked, "no device");
            Check(DeviceInputs.HeadTracking(true, true, true, false) == TrackingState.NotTracked, "no rotation");
        }

        static void PoseTimes()
        {
            const long read = 1000000000L;
            // Quest 3 at 90 Hz with 18 ms motion to photon.
            long m2p = DeviceInputs.PoseValidAtNs(read, true, 0.018f, true, 90);
            Check(Math.Abs(m2p - (read + 18000000L)) <= 1000, "motion to photon: " + (m2p - read));
            // No latency from the runtime: two frames at the refresh rate.
            long two = DeviceInputs.PoseValidAtNs(read, false, 0, true, 72);
            Check(Math.Abs(two - (read + 27777777L)) <= 1, "two frames at 72 Hz: " + (two - read));
            // A reading that cannot be right is not believed.
            Check(DeviceInputs.PoseValidAtNs(read, true, 0.5f, false, 0) == read, "0.5 s is not a latency");
            Check(DeviceInputs.PoseValidAtNs(read, true, -0.01f, true, 1000) == read, "nothing believable");
        }

        static void PinchStrengths()
        {
            PinchSource source;
            Check(DeviceInputs.PinchStrength(true, 0.94f, out source) == 0.94f && source == PinchSource.FingerShape, "finger shape");
            Check(DeviceInputs.PinchStrength(true, 1.3f, out source) == 1f, "clamped");
            Check(DeviceInputs.PinchStrength(false, 0.9f, out source) == 0f && source == PinchSource.None, "none");
            Check(DeviceInputs.PinchStrength(true, float.NaN, out source) == 0f && source == PinchSource.None, "NaN");
            // XR Hands' OpenXR configuration: 1 at 10 mm, 0 at 45 mm, linear between.
            Check(DeviceInputs.OpenXrFingerShapePinch(0.005f) == 1f && DeviceInputs.OpenXrFingerShapePinch(0.05f) == 0f, "ends");
            Check(Math.Abs(DeviceInputs.OpenXrFingerShapePinch(0.012f) - 0.942857f) < 1e-4, "12 mm");
            // A 12 mm pinch closes the gesture; the old invented strength (1 - gap / 5 cm)
            // gave 0.76 there, below the 0.8 a pinch needs.
            var g = new PinchGesture();
            const long ms = 1000000L;
            var open = Pinch(0.07f, DeviceInputs.OpenXrFingerShapePinch(0.07f));
            var closed = Pinch(0.012f, DeviceInputs.OpenXrFingerShapePinch(0.012f));
            g.Update(open, 0);
            g.Update(closed, 10 * ms);
            Check(g.Update(closed, 80 * ms), "a 12 mm pinch closes");
        }

        static void Recentres()
        {
            var r = new RecentreCounter();
            const long s = 1000000000L;
            r.OriginUpdated(0);
            r.OriginUpdated(s / 10);
            r.OriginUpdated(s / 5);
            Check(r.Count == 1, "one recentre's several events count once: " + r.Count);
            r.OriginUpdated(5 * s);
            Check(r.Count == 2, "a later one counts: " + r.Count);
        }

        static void PokeButtons()
        {
            var b = new PokeButton();
            var centre = new Vec3(0, 0, 0);
            Check(!b.Update(true, new Vec3(0.1f, 0, 0), centre), "far");
            Check(b.Update(true, new Vec3(0.01f, 0, 0), centre), "pressed");
            Check(!b.Update(true, new Vec3(0.005f, 0, 0), centre), "held: once");
            Check(!b.Update(true, new Vec3(0.03f, 0, 0), centre), "not far enough to re-arm");
            Check(!b.Update(true, new Vec3(0.01f, 0, 0), centre), "still held");
            Check(!b.Update(true, new Vec3(0.05f, 0, 0), centre), "released");
            Check(b.Update(true, new Vec3(0.0f, 0, 0), centre), "pressed again");
            Check(!b.Update(false, new Vec3(0.0f, 0, 0), centre), "untracked: nothing");
        }

        static Hand Pinch(float gapM, float strength)
        {
            var h = new Hand { Tracked = true, Confidence = 1, PinchStrength = strength };
            h.Joints[Hand.ThumbTip].Position = new Vec3(0, 0, 0);
            h.Joints[Hand.IndexTip].Position = new Vec3(gapM, 0, 0);
            return h;
        }

        static void PinchHysteresis()
        {
            var g = new PinchGesture();
            long ms = 1000000;
            Check(!g.Update(Pinch(0.05f, 0), 0), "open");
            Check(!g.Update(Pinch(0.01f, 0.9f), 10 * ms), "closing starts");
            Check(!g.Update(Pinch(0.01f, 0.9f), 40 * ms), "not yet held 60 ms");
            Check(g.Update(Pinch(0.01f, 0.9f), 80 * ms), "held: a pinch");
            Check(!g.Update(Pinch(0.01f, 0.9f), 200 * ms), "still closed: no second pinch");
            Check(!g.Update(Pinch(0.025f, 0.7f), 300 * ms) && g.Closed, "between the thresholds nothing changes");
            Check(!g.Update(Pinch(0.05f, 0.1f), 400 * ms), "opening starts");
            Check(!g.Update(Pinch(0.05f, 0.1f), 470 * ms) && !g.Closed, "open again");
            Check(!g.Update(Pinch(0.01f, 0.9f), 500 * ms), "closing again");
            Check(g.Update(Pinch(0.01f, 0.9f), 570 * ms), "the second pinch");
        }

        static void JointOrderRoundTrip()
        {
            Check(JointOrder.UnityIdOf(0) == 2 && JointOrder.UnityIdOf(1) == 1, "palm and wrist swap");
            Check(JointOrder.UnityIdOf(Hand.ThumbTip) == 6 && JointOrder.UnityIdOf(Hand.IndexTip) == 11, "tips");
            var seen = new HashSet<int>();
            for (int i = 0; i < Hand.JointCount; i++)
            {
                int u = JointOrder.UnityIdOf(i);
                Check(u >= 1 && u <= 26 && seen.Add(u), "a distinct Unity id for " + i);
                Check(JointOrder.OpenXrIndexOf(u) == i, "round trip " + i);
            }
            Check(JointOrder.OpenXrIndexOf(0) == -1 && JointOrder.OpenXrIndexOf(27) == -1, "invalid ids");
        }

        static void AxisEditing()
        {
            var e = new AxisEditor();
            long ms = 1000000;
            var a = new Vec3(0, 1, 0);
            var b = new Vec3(0, 1.4f, 0);
            Check(e.Update(true, a, 0) == null, "pinch");
            var q1 = e.Update(false, a, 100 * ms);
            Check(q1 != null && q1.Point == AxisPoint.Q1 && q1.Action == PointAction.Placed, "released: q1 placed");
            e.Update(true, b, 200 * ms);
            var q2 = e.Update(false, b, 300 * ms);
            Check(q2 != null && q2.Point == AxisPoint.Q2 && q2.Action == PointAction.Placed, "then q2");
            // Drag q1 by 10 cm.
            e.Update(true, new Vec3(0.01f, 1, 0), 400 * ms);
            Check(e.Grabbed == 0, "q1 grabbed");
            e.Update(true, new Vec3(0.1f, 1, 0), 500 * ms);
            var moved = e.Update(false, new Vec3(0.1f, 1, 0), 600 * ms);
            Check(moved != null && moved.Action == PointAction.Moved && moved.Position.X == 0.1f, "moved");
            // Hold q2 still for a second: removed.
            e.Update(true, b, 700 * ms);
            var removed = e.Update(true, b, 1750 * ms);
            Check(removed != null && removed.Point == AxisPoint.Q2 && removed.Action == PointAction.Removed, "removed");
            Check(e.Update(false, b, 1800 * ms) == null && !e.PointAt(1).HasValue, "nothing on release");
            // A pinch that wanders before release places nothing.
            e.Update(true, new Vec3(0, 2, 0), 1900 * ms);
            Check(e.Update(false, new Vec3(0.2f, 2, 0), 2000 * ms) == null, "a swipe is not a placement");
        }

        static void Fuzz()
        {
            var rng = new Random(7);
            int rejected = 0;
            foreach (var bin in Directory.GetFiles(fixtures, "*.bin"))
            {
                var good = File.ReadAllBytes(bin);
                for (int k = 0; k < 200; k++)
                {
                    var bad = (byte[])good.Clone();
                    if (k % 2 == 0) Array.Resize(ref bad, rng.Next(bad.Length));
                    else bad[rng.Next(bad.Length)] ^= (byte)(1 + rng.Next(255));
                    try { Codec.Decode(bad); }
                    catch (DecodeException) { rejected++; }
                }
            }
            Check(rejected > 1000, rejected + " rejected");
        }
    }
}
