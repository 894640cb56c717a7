// A headless headset: the C# core under Mono playing an annotator against a real server,
// for tests/e2e/unity_client.rs. It connects, syncs its clock, selects the object and view,
// places q1 and q2, streams poses at 72 Hz and both hands at 30 Hz, and records a take by
// pinching the left hand (the right one interacts). Then it waits for the server to go away,
// selects a second object while the server is down, and once reconnected records a second
// take. Every event is one line on stdout; exit 0 when everything happened.
//
// It plays the runtime as a Quest does: pinch strengths are XR Hands' finger-shape values
// for the fingertip gaps (DeviceInputs.OpenXrFingerShapePinch: a pinch's tip centres are
// 12 mm apart, 0.94), and the head's tracking state goes through DeviceInputs.HeadTracking;
// with "lost", the runtime loses the head for one second in the middle of the take and
// recentres the origin as it finds it again.
//
// usage: HeadlessHeadset.exe URL TOKEN OBJECT_1 OBJECT_2 [TAKE_SECONDS [once [lost]]]
using System;
using System.Threading;
using Vrgps.Core;

public static class HeadlessHeadset
{
    static readonly object Out = new object();
    static volatile bool pinching;
    static volatile bool streaming = true;
    static volatile bool headLost;
    static readonly RecentreCounter recentres = new RecentreCounter();
    static bool loseHead;

    static void Say(string line)
    {
        lock (Out) Console.WriteLine(line);
    }

    static void WaitFor(Func<bool> condition, double seconds, string what)
    {
        var deadline = DateTime.UtcNow.AddSeconds(seconds);
        while (!condition())
        {
            if (DateTime.UtcNow > deadline) throw new TimeoutException("timed out waiting for " + what);
            Thread.Sleep(10);
        }
    }

    /// <summary>A hand: wrist at <paramref name="wrist"/>, thumb and index tips
    /// <paramref name="gapM"/> apart, other joints along the fingers; its pinch strength as
    /// XR Hands' finger shape gives it for that gap on OpenXR.</summary>
    static Hand MakeHand(Vec3 wrist, float gapM)
    {
        PinchSource source;
        float strength = DeviceInputs.PinchStrength(true, DeviceInputs.OpenXrFingerShapePinch(gapM), out source);
        var h = new Hand { Tracked = true, Confidence = 0.95f, PinchStrength = strength };
        for (int i = 0; i < Hand.JointCount; i++)
        {
            // Fingers fan out along +z; 2 cm per joint.
            int finger = i < 2 ? 0 : (i - 2) / 4 + (i >= 6 ? 1 : 0);
            float along = i < 2 ? 0 : 0.02f * (1 + (i - 2) % 4);
            h.Joints[i] = new Joint
            {
                Position = new Vec3(wrist.X + 0.015f * finger, wrist.Y, wrist.Z + 0.03f + along),
                Rotation = Quat.Identity,
                RadiusM = 0.008f,
                Flags = JointFlags.All,
            };
        }
        var tip = new Vec3(wrist.X, wrist.Y, wrist.Z + 0.12f);
        h.Joints[Hand.ThumbTip].Position = new Vec3(tip.X - gapM / 2, tip.Y, tip.Z);
        h.Joints[Hand.IndexTip].Position = new Vec3(tip.X + gapM / 2, tip.Y, tip.Z);
        return h;
    }

    static void Stream(HeadsetClient client)
    {
        var gesture = new PinchGesture();
        int frame = 0;
        long nextStatus = 0;
        while (streaming)
        {
            long now = client.NowNs();
            double t = now / 1e9;
            // The runtime's head state: lost means not tracked, position and rotation stale.
            bool lost = headLost;
            var head = DeviceInputs.HeadTracking(true, !lost, !lost, !lost);
            client.SendPose(new Vec3(0.02f * (float)Math.Sin(t), 1.6f, -0.4f), Quat.Identity, head, now);
            if (now >= nextStatus || lost)
            {
                uint count;
                lock (recentres) count = recentres.Count;
                client.SendStatus(0.8f, false, head == TrackingState.NotTracked, count);
                nextStatus = now + 1000000000L;
            }
            if (frame++ % 2 == 0)
            {
                var left = pinching ? MakeHand(new Vec3(-0.3f, 1.2f, 0.1f), 0.012f) : MakeHand(new Vec3(-0.3f, 1.2f, 0.1f), 0.07f);
                var right = MakeHand(new Vec3(0.25f, 1.0f, 0.35f + 0.05f * (float)Math.Sin(t)), 0.03f);
                client.SendHands(left, right, now);
                // The headset's own cue: the gesture toggles its belief, repeated in every pose.
                if (gesture.Update(left, now))
                {
                    client.Recording = !client.Recording;
                    Say("cue pinch recording=" + client.Recording);
                }
            }
            Thread.Sleep(14);
        }
    }

    static void PinchOnce()
    {
        pinching = true;
        Thread.Sleep(300);
        pinching = false;
    }

    static void Take(HeadsetClient client, string label, double seconds)
    {
        uint before = client.LastRecordingState == null ? 0 : client.LastRecordingState.TakeCount;
        PinchOnce();
        WaitFor(() => client.LastRecordingState != null && client.LastRecordingState.State == RecState.Recording, 10, label + " to start");
        Say(label + " started episode=" + client.LastRecordingState.EpisodeId);
        if (loseHead && seconds > 2)
        {
            Thread.Sleep((int)((seconds - 1) * 500));
            headLost = true;
            Say(label + " head tracking lost");
            Thread.Sleep(1000);
            headLost = false;
            // The runtime re-localises as tracking comes back: the origin moves.
            lock (recentres) recentres.OriginUpdated(client.NowNs());
            Say(label + " head tracking back, origin recentred");
            Thread.Sleep((int)((seconds - 1) * 500));
        }
        else
        {
            Thread.Sleep((int)(seconds * 1000));
        }
        PinchOnce();
        WaitFor(() => client.LastRecordingState.State != RecState.Recording && client.LastRecordingState.TakeCount > before, 10, label + " to stop");
        Say(label + " stopped take_count=" + client.LastRecordingState.TakeCount + " episode=" + client.LastRecordingState.EpisodeId);
    }

    public static int Main(string[] args)
    {
        if (args.Length < 4)
        {
            Console.Error.WriteLine("usage: HeadlessHeadset.exe URL TOKEN OBJECT_1 OBJECT_2 [TAKE_SECONDS [once [lost]]]");
            return 2;
        }
        double takeS = args.Length > 4 ? double.Parse(args[4], System.Globalization.CultureInfo.InvariantCulture) : 3;
        loseHead = args.Length > 6 && args[6] == "lost";
        var hello = new Hello { DeviceId = "headless-mono", AppVersion = "0.1.0", TrackingOrigin = TrackingOrigin.Stage, InteractingHand = Handedness.Right };
        var client = new HeadsetClient(new Uri(args[0]), args[1], hello, new MonotonicClock());
        // A wss:// server's certificate fingerprint to pin, as the rig's setting does.
        client.PinnedCertificateSha256 = Environment.GetEnvironmentVariable("VRGPS_PIN");
        client.ConnectionChanged += s => Say("connection " + s);
        client.Acked += id => Say("ack " + id);
        client.Rejected += r => Say("reject " + r.RequestId + " " + r.Code + " " + r.Reason);
        client.RecordingStateChanged += s => Say("recording_state " + s.State + " takes=" + s.TakeCount);
        client.Log += l => Say("log " + l);
        try
        {
            client.Start();
            WaitFor(() => client.State == ConnectionState.Connected && client.Clock.Exchanges >= 4, 15, "the connection's burst of clock exchanges");
            Say("clock offset_ns=" + client.Clock.OffsetNs + " delay_ns=" + client.Clock.DelayNs);
            var streamer = new Thread(() => Stream(client)) { IsBackground = true };
            streamer.Start();
            var select = client.SelectObject(args[2], PartClass.Door);
            var view = client.SetView(0);
            client.PlacePoint(AxisPoint.Q1, PointAction.Placed, new Vec3(0.3f, 0.8f, 0.5f));
            client.PlacePoint(AxisPoint.Q2, PointAction.Placed, new Vec3(0.3f, 1.2f, 0.5f));
            WaitFor(() => client.Session.PendingCount == 0, 10, "acks of select " + select + " and view " + view);
            Thread.Sleep(300);
            Take(client, "take1", takeS);
            if (args.Length > 5 && args[5] == "once")
            {
                // One take, then the app quits (a restart runs it again, its clock from zero).
                streaming = false;
                Say("dropped_stream_messages=" + client.Queue.Dropped);
                client.Stop();
                Say("done");
                return 0;
            }
            Say("ready-for-restart");
            WaitFor(() => client.State != ConnectionState.Connected, 60, "the server to go away");
            Say("lost connection");
            var second = client.SelectObject(args[3], PartClass.Door);
            Say("queued select_object " + second + " while disconnected");
            int connections = client.Connections;
            WaitFor(() => client.State == ConnectionState.Connected && client.Connections > connections, 60, "the reconnection");
            WaitFor(() => client.Session.PendingCount == 0, 15, "the ack of select " + second);
            Say("acked-after-reconnect " + second);
            WaitFor(() => client.Clock.Exchanges >= 8, 10, "the new connection's burst of clock exchanges");
            // The camera comes back with the server: give it a moment, as an annotator would.
            Thread.Sleep(2000);
            Take(client, "take2", takeS);
            streaming = false;
            Say("dropped_stream_messages=" + client.Queue.Dropped);
            client.Stop();
            Say("done");
            return 0;
        }
        catch (Exception e)
        {
            Say("failed: " + e.Message);
            client.Stop();
            return 1;
        }
    }
}
