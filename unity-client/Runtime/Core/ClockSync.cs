// The headset side of the NTP-style clock exchange: a burst of ClockPings at connection
// start (a good estimate at once, whatever the first exchange cost) and then one every few
// seconds, each ClockPong completed with T4 and sent back so the server's clock
// model sees every exchange. The offset kept here (lowest-delay exchange of the last few)
// is for display only: the server fits the real model.
using System.Collections.Generic;

namespace Vrgps.Core
{
    public sealed class ClockSync
    {
        /// <summary>Time between pings, ns.</summary>
        public long IntervalNs = 2000000000L;
        /// <summary>Exchanges the display estimate looks back over.</summary>
        public int Window = 16;
        /// <summary>Pings of the burst at connection start, and the time between them, ns.</summary>
        public int Burst = 4;
        public long BurstIntervalNs = 100000000L;
        int burstLeft;

        uint seq;
        long nextPingNs = long.MinValue;
        readonly Dictionary<uint, long> outstanding = new Dictionary<uint, long>();
        readonly Queue<long[]> recent = new Queue<long[]>();

        /// <summary>Completed exchanges.</summary>
        public int Exchanges { get; private set; }

        /// <summary>Host minus headset clock, ns, from the lowest-delay recent exchange.</summary>
        public long OffsetNs { get; private set; }

        /// <summary>That exchange's round-trip delay, ns.</summary>
        public long DelayNs { get; private set; }

        public bool HasEstimate { get { return Exchanges > 0; } }

        /// <summary>A new connection: ping at once.</summary>
        public void Reset()
        {
            nextPingNs = long.MinValue;
            burstLeft = Burst;
            outstanding.Clear();
        }

        /// <summary>The ping to send now, or null if none is due.</summary>
        public ClockPing MaybePing(long nowHeadsetNs)
        {
            if (nowHeadsetNs < nextPingNs) return null;
            if (burstLeft > 0) burstLeft--;
            nextPingNs = nowHeadsetNs + (burstLeft > 0 ? BurstIntervalNs : IntervalNs);
            seq++;
            outstanding[seq] = nowHeadsetNs;
            // Pings never answered (a lost connection) are forgotten.
            if (outstanding.Count > 32) outstanding.Clear();
            return new ClockPing { Seq = seq, T1HeadsetNs = nowHeadsetNs };
        }

        /// <summary>Completes a pong from the server (T4 = now) and returns it to be sent
        /// back; null when it answers no ping of this connection.</summary>
        public ClockPong Complete(ClockPong pong, long nowHeadsetNs)
        {
            long t1;
            if (!outstanding.TryGetValue(pong.Seq, out t1) || t1 != pong.T1HeadsetNs) return null;
            outstanding.Remove(pong.Seq);
            var done = new ClockPong
            {
                Seq = pong.Seq,
                T1HeadsetNs = pong.T1HeadsetNs,
                T2HostNs = pong.T2HostNs,
                T3HostNs = pong.T3HostNs,
                T4HeadsetNs = nowHeadsetNs,
            };
            long delay = (done.T4HeadsetNs - done.T1HeadsetNs) - (done.T3HostNs - done.T2HostNs);
            long offset = ((done.T2HostNs - done.T1HeadsetNs) + (done.T3HostNs - done.T4HeadsetNs)) / 2;
            recent.Enqueue(new[] { delay, offset });
            while (recent.Count > Window) recent.Dequeue();
            long best = long.MaxValue;
            foreach (var e in recent)
            {
                if (e[0] < best)
                {
                    best = e[0];
                    DelayNs = e[0];
                    OffsetNs = e[1];
                }
            }
            Exchanges++;
            return done;
        }
    }
}
